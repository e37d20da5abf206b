"""`vservo bench …`: benchmarks that print figures. This module owns the `bench` group and its
`scenarios` subcommand; other subcommands (faults, soak, …) live in their own modules, each with
`register(bench_subparsers) -> None`, listed in SUBCOMMAND_MODULES."""

from __future__ import annotations

import argparse
import importlib
import json
from pathlib import Path

from vservo.servo.errors import InputError

# modules adding `vservo bench <name>` subcommands: each has register(bench_subparsers)
SUBCOMMAND_MODULES: list[str] = [
    "vservo.daemon.commands.bench_faults",
    "vservo.daemon.commands.bench_soak",
    "vservo.daemon.commands.bench_perf",
]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run benchmarks and print figures",
                       description="Benchmarks of the control laws and the daemon.")
    bench_sub = p.add_subparsers(dest="bench_command", metavar="BENCH", required=True)
    register_scenarios(bench_sub)
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(bench_sub)


def register_scenarios(bench_sub: argparse._SubParsersAction) -> None:
    from vservo.servo.laws.registry import LAW_NAMES, REGISTERED

    p = bench_sub.add_parser(
        "scenarios", help="run control laws on the papers' scenarios",
        description="Run control laws in a kinematic closed loop (camera twist integrated exactly on SE(3)) "
                    "on scenario files; runaways are reported as failures. Without --scenario: the "
                    "project's copies of the papers' scenarios. A point leaving the image ends the run as "
                    "visibility-lost. `planned` gives one row per planner.calibration_cases entry. Exit "
                    "code 0 when every run finished (converged or not), 2 for a bad scenario file or option.")
    p.add_argument("--law", action="append", choices=REGISTERED, metavar="NAME",
                   help=f"law to run (repeatable; default all of: {', '.join(LAW_NAMES)})")
    p.add_argument("--scenario", action="append", metavar="FILE", help="scenario YAML file (repeatable)")
    p.add_argument("--json", action="store_true", help="print a JSON list, one object per (scenario, law)")
    p.add_argument("--plot", metavar="DIR", help="write one PNG per (scenario, law) into DIR")
    p.add_argument("--gain", type=float, default=0.5, help="law gain λ (1/s, default 0.5)")
    p.add_argument("--dt", type=float, default=0.05, help="control period (s, default 0.05)")
    p.add_argument("--max-iterations", type=int, default=3000)
    p.add_argument("--noise-px", type=float, default=0.0, help="uniform pixel noise ± (px)")
    p.add_argument("--quantisation-px", type=float, default=0.0, help="pixel grid step (px)")
    p.add_argument("--intrinsics-error", type=float, default=0.0, help="relative error of the law's camera")
    p.add_argument("--depth-noise-mm", type=float, default=None,
                   help="take depths per corner from a simulated depth camera with this ± noise (mm) "
                        "instead of from the (estimated) tag pose")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--planner", action="append", default=[], metavar="KEY=VALUE",
                   help="override a planner key of the `planned` runs, in PlannerConfig's names and SI units "
                        "(repeatable; e.g. secant_rate=0 for the paper's fixed L̂)")
    p.set_defaults(func=run_scenarios)


def planner_overrides(items: list[str]) -> dict[str, object]:
    """KEY=VALUE pairs of the planner's settings as a config's `planner:` section gives them (values in
    YAML, joint bands in degrees), checked as that section is; the given ones by PlannerConfig field (SI)."""
    from vservo.drivers.yaml_file import parse_yaml
    from vservo.servo.planning.planner import PlannerConfig
    from vservo.servo.schema import file_fields, load

    keys = file_fields(PlannerConfig)
    given: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in keys:
            raise InputError(f"--planner {item!r}: expected KEY=VALUE with KEY one of {', '.join(keys)}")
        given[key] = parse_yaml(value, f"--planner {key}")
    spec = load(PlannerConfig, given, "--planner", "planner")
    return {keys[k].name: getattr(spec, keys[k].name) for k in given}


def run_scenarios(args: argparse.Namespace) -> int:
    from vservo.servo.laws.registry import LAW_NAMES, make_law
    from vservo.sim_backends.scenario import (
        RunConfig,
        builtin_scenarios,
        load_scenario,
        planned_benchmark,
        run_scenario,
    )

    if args.dt <= 0 or args.max_iterations < 1 or args.gain <= 0:
        raise InputError("--dt, --gain and --max-iterations must be positive")
    files = [Path(f) for f in args.scenario] if args.scenario else builtin_scenarios()
    scenarios = [load_scenario(f) for f in files]  # all validated before anything runs
    overrides = planner_overrides(args.planner)
    cfg = RunConfig(dt=args.dt, max_iterations=args.max_iterations, noise_px=args.noise_px,
                    quantisation_px=args.quantisation_px, intrinsics_error=args.intrinsics_error,
                    seed=args.seed, depth_source="pose" if args.depth_noise_mm is None else "image",
                    depth_noise_m=(args.depth_noise_mm or 0.0) / 1000.0)
    if args.plot:  # a missing plots extra fails before anything runs
        from vservo.sim_backends.plots import plot_run
    rows = []
    for sc in scenarios:
        for name in args.law or LAW_NAMES:
            if name == "planned":  # one row per calibration case (002 §VII-C), noise-free and noisy
                results = planned_benchmark(sc, cfg, args.gain, **overrides)
            else:
                results = [run_scenario(sc, make_law(name, gain=args.gain), cfg)]
            for result in results:
                rows.append(result.summary())
                if args.plot:
                    tag = f"_{result.calibration_case}" if result.calibration_case else ""
                    tag += f"_noise{result.noise_px:g}px" if result.noise_px else ""
                    plot_run(result, sc, Path(args.plot) / f"{sc.name}_{name}{tag}.png")
                if not args.json:
                    _print_row(rows[-1])
    if args.json:
        print(json.dumps(rows, indent=1), flush=True)
    return 0


def _fmt(v: object, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _print_row(r: dict) -> None:
    status = "ok" if r["converged"] else f"FAIL ({r['failure']})"
    tags = [t for t in (r.get("calibration_case"), f"±{r['noise_px']:g}px" if "noise_px" in r else None) if t]
    law = r["law"] + (f"[{', '.join(tags)}]" if tags else "")
    if "max_tracking_error_px" in r:
        status += f" tracking<={_fmt(r['max_tracking_error_px'], '.2f')}px"
        if "paper_tracking_px" in r:
            status += f" (paper <{r['paper_tracking_px']:g})"
    planned = f" (plan {_fmt(r['planned_margin_px'], '.1f')})" if "planned_margin_px" in r else ""
    print(f"{r['scenario']:26s} {law:24s} it={r['iterations']:5d} "
          f"err={_fmt(r['final_error_px'], '8.3f')}px retreat={_fmt(r['max_retreat_ratio'], '7.3f')} "
          f"margin={_fmt(r['min_border_margin_px'], '8.1f')}px{planned} "
          f"path={_fmt(r['path_length_ratio'], '6.3f')} {status}", flush=True)
