"""The planner of 002_26c9a03aa09f40ed.txt, printed, not asserted.

Default: planning time for N = 500 and 800 waypoints (known and unknown target, on mezouar-planar-large),
spline evaluation per tick and one step of the `planned` tracking law.

--cases: the tracking error of each calibration case of the planner scenarios, the paper's figure beside
the paper's law (fixed L̂, `secant_rate: 0`) and ours (the secant estimate of L̂'s intrinsics and depth
scale), noise-free and with the scenario's ±noise_px corner noise (docs/planner.md, Table 1).

--causes: the paper's law on mezouar-planar-large with one error at a time (d̂* alone, the intrinsics
alone, their focal lengths or their principal point alone), and tracked with the true L of the current
view (an oracle reading the simulator's pose): what each error costs, and what no L̂ removes because the
plan itself is off (§IV-E's assumption (27)) (docs/planner.md, Table 2).

--sweep: the paper's law on mezouar-planar-large's coarse and bad cases against the gain λ and the
waypoint period T (the plan lasts K·T): its lag scales with 1/(λT) (docs/planner.md, Table 3).

Run: .venv/bin/python bench/bench_planner.py [--repeat R] [--ticks K] [--cases [SCENARIO ...]] [--causes]
[--sweep]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from unittest import mock

import numpy as np

from vservo.bench.perf import planner_case
from vservo.servo.camera import PinholeCamera
from vservo.servo.features import point_interaction_px
from vservo.servo.laws.planned import PlannedIBVS
from vservo.servo.planning.planner import PlannerConfig, plan_known, plan_unknown
from vservo.servo.planning.potentials import parameterisation_jacobian
from vservo.servo.planning.trajectory import ImageTrajectory
from vservo.servo.se3 import inv, transform_points
from vservo.sim_backends import scenario
from vservo.sim_backends.scenario import (
    SCENARIO_DIR,
    RunConfig,
    _Sensor,
    goal_of,
    load_scenario,
    planned_runs,
)

CASE_SCENARIOS = ("mezouar-planar-large", "mezouar-goal-near-edge", "mezouar-nonplanar")


def timings(repeat: int, ticks: int) -> None:
    sc, X_CT, X_DT, p_i, p_s = planner_case()
    print(f"{'target':8s} {'N':>5s} {'waypoints':>9s} {'s/plan':>8s}")
    plan = None
    for target in ("known", "unknown"):
        for n in (500, 800):
            cfg = PlannerConfig(waypoints=n, target=target)
            t0 = time.perf_counter()
            for _ in range(repeat):
                if target == "known":
                    plan = plan_known(sc.camera, X_CT, X_DT, sc.points_T, cfg)
                else:
                    plan = plan_unknown(sc.camera, p_i, p_s, cfg)
            s = (time.perf_counter() - t0) / repeat
            print(f"{target:8s} {n:5d} {len(plan.t):9d} {s:8.3f}")
    tr = ImageTrajectory(plan)
    ts = [tr.duration * k / ticks for k in range(ticks)]
    t0 = time.perf_counter()
    for t in ts:
        tr.at(t)
    print(f"spline evaluation (s*, ds*/dt, Z*): {(time.perf_counter() - t0) / ticks * 1e6:.1f} µs/tick")
    goal = goal_of(sc)
    for rate in (0.0, 1.0):  # the paper's fixed L̂, and with the secant estimate (servo/planning/secant.py)
        law = PlannedIBVS(target="known", secant_rate=rate)
        obs = _Sensor(sc, RunConfig()).observe(X_CT, p_i, 0.0)
        law.step(obs, goal)  # plans
        steps = 2000
        t0 = time.perf_counter()
        for k in range(steps):
            obs.t = 0.05 * k
            law.step(obs, goal)
        print(f"planned tracking-law step (secant_rate {rate:g}): "
              f"{(time.perf_counter() - t0) / steps * 1e3:.3f} ms")


def _cell(r) -> str:
    """A run's tracking error, or how it failed."""
    if not r.converged:
        return "lost" if r.failure == "visibility-lost" else "failed"
    return f"{r.max_tracking_error_px:.2f}"


def cases(names: list[str]) -> None:
    """Table 1 of docs/planner.md: per case, the paper's figure, the paper's law, ours (noise-free, noisy).
    A cell is the largest tracking error (px) of a run that converged with every point in view."""
    head = (f"{'scenario':24s} {'case':8s} {'paper':>6s} | {'paper law':>9s} {'±noise':>8s} | "
            f"{'ours':>6s} {'±noise':>8s}")
    print(head)
    print("-" * len(head))
    for name in names:
        sc = load_scenario(SCENARIO_DIR / f"{name}.yaml")
        cfg = RunConfig(max_iterations=20_000)
        noisy = dataclasses.replace(cfg, noise_px=sc.noise_px)
        columns = [planned_runs(sc, c, secant_rate=rate) for rate in (0.0, 1.0) for c in (cfg, noisy)]
        for k, case in enumerate(sc.calibration_cases):
            paper = "-" if case.paper_tracking_px is None else f"<{case.paper_tracking_px:g}"
            a, b, c, d = (_cell(col[k]) for col in columns)
            print(f"{name:24s} {case.name:8s} {paper:>6s} | {a:>9s} {b:>8s} | {c:>6s} {d:>8s}", flush=True)
    print("(noise: each scenario's planner.noise_px, seed 0; gain 0.5, T = dt = 0.05 s; 'lost': a point "
          "left the image)")


@dataclasses.dataclass(frozen=True)
class _PartlyWrong(PinholeCamera):
    """A true camera whose `with_intrinsics_error` (the law's camera in the scenario runner) moves only the
    focal lengths or only the principal point."""

    part: str = "focal"

    def with_intrinsics_error(self, rel: float) -> PinholeCamera:
        k = (1 + rel, 1.0) if self.part == "focal" else (1.0, 1 + rel)
        return PinholeCamera(self.fx * k[0], self.fy * k[0], self.cx * k[1], self.cy * k[1], self.width,
                             self.height, self.dist)


def _oracle_run(sc, case, cfg: RunConfig):
    """The case tracked with L̂ = the true pixel interaction matrix of the current view (true intrinsics,
    true depths), read from the simulator's pose."""
    truth: dict[str, object] = {}
    observe = scenario._Sensor.observe

    def seen(self, X_CT, uv, t, q=None):
        truth["X_CT"] = X_CT
        return observe(self, X_CT, uv, t, q)

    class Oracle(PlannedIBVS):
        def step(self, obs, goal):
            p = transform_points(truth["X_CT"], sc.points_T)
            L = point_interaction_px(p[:, :2] / p[:, 2:3], p[:, 2], sc.camera)
            self.model.model = lambda points, depths, fallback: L
            return super().step(obs, goal)

    law = Oracle(0.5, **{"period_s": cfg.dt, **sc.planner, "secant_rate": 1.0, "d_star_m": case.d_star_m})
    run = dataclasses.replace(cfg, intrinsics_error=case.intrinsics_error)
    with mock.patch.object(scenario._Sensor, "observe", seen):
        return scenario.run_scenario(sc, law, run)


def _paper_law(sc, case, cfg: RunConfig, err: float, d_star: float, camera: PinholeCamera | None = None):
    """The paper's law on the case with its intrinsics error and d̂* replaced (and the true camera)."""
    one = dataclasses.replace(sc, camera=camera or sc.camera, calibration_cases=(
        dataclasses.replace(case, intrinsics_error=err, d_star_m=d_star),))
    return _cell(planned_runs(one, cfg, secant_rate=0.0)[0])


def _image_speeds(sc) -> dict[str, np.ndarray]:
    """Along the known-target plan of the scenario (true poses, T = 0.05 s): the image velocity of the
    camera's translation (S v / d*), of its rotation (Q ω) and of both, per waypoint. A d̂* error leaves
    (d̂*/d* − 1) of the first uncompensated in the paper's feed-forward L̂⁺ ∂s*/∂t."""
    plan = plan_known(sc.camera, inv(sc.X_TC_initial), inv(sc.X_TC_desired), sc.points_T,
                      PlannerConfig(target="known"))
    out: dict[str, list[float]] = {"translation": [], "rotation": [], "total": []}
    for k in range(len(plan.t) - 1):
        V = parameterisation_jacobian(plan.upsilon[k]) @ (plan.upsilon[k + 1] - plan.upsilon[k]) / 0.05
        L = point_interaction_px(sc.camera.pixels_to_normalized(plan.points_px[k], undistort=False),
                                 plan.depths_m[k], sc.camera)
        vt, vr = L[:, :3] @ V[:3], L[:, 3:] @ V[3:]
        for key, v in (("translation", vt), ("rotation", vr), ("total", vt + vr)):
            out[key].append(float(np.linalg.norm(v)))
    return {k: np.array(v) for k, v in out.items()}


def causes() -> None:
    """Table 2 of docs/planner.md: the paper's law with one error at a time, and the oracle."""
    sc = load_scenario(SCENARIO_DIR / "mezouar-planar-large.yaml")
    cfg = RunConfig(max_iterations=20_000)
    d_true = float(-sc.X_TC_desired[2, 3])  # the desired camera's distance to the target plane (z = 0)
    c = sc.camera
    print(f"{'case':8s} {'both':>8s} {'d* alone':>9s} {'intr.':>7s} {'focal':>7s} {'pp':>7s} | "
          f"{'true L':>7s}")
    for case in sc.calibration_cases[1:]:
        e, d = case.intrinsics_error, case.d_star_m
        row = [_paper_law(sc, case, cfg, e, d), _paper_law(sc, case, cfg, 0.0, d),
               _paper_law(sc, case, cfg, e, d_true)]
        row += [_paper_law(sc, case, cfg, e, d_true, _PartlyWrong(c.fx, c.fy, c.cx, c.cy, c.width, c.height,
                                                                  c.dist, part)) for part in ("focal", "pp")]
        print(f"{case.name:8s} {row[0]:>8s} {row[1]:>9s} {row[2]:>7s} {row[3]:>7s} {row[4]:>7s} | "
              f"{_cell(_oracle_run(sc, case, cfg)):>7s}", flush=True)
    speeds = _image_speeds(sc)
    print("image speed along the known-target plan, px/s (norm over the points' 2N coordinates), median "
          "and max: " + ", ".join(f"{k} {np.median(v):.0f}/{np.max(v):.0f}" for k, v in speeds.items()))
    print(f"(paper's law, noise-free; 'd* alone': the case's d̂* with the true intrinsics; 'intr.': the "
          f"case's intrinsics error with d̂* = d* = {d_true:g} m, on focal lengths and principal point, "
          "'focal' and 'pp' on one of them; 'true L': the case's plan tracked with the true L of the current "
          "view)")


def sweep() -> None:
    """Table 3 of docs/planner.md: the paper's law against λ and T on mezouar-planar-large."""
    sc = load_scenario(SCENARIO_DIR / "mezouar-planar-large.yaml")
    print(f"{'T (s)':>6s} {'gain':>5s} {'λT':>6s} | {'coarse':>8s} {'bad':>8s}")
    grid = [(T, gain) for T in (0.05, 0.1, 0.2, 0.4) for gain in (0.5, 1.0, 2.0)]
    for T, gain in [*grid, (0.05, 4.0), (0.05, 8.0), (0.05, 12.0)]:  # and a higher gain at the control rate
        row = []
        for case in sc.calibration_cases[1:]:
            one = dataclasses.replace(sc, calibration_cases=(case,))
            (r,) = planned_runs(one, RunConfig(max_iterations=20_000), gain, secant_rate=0.0, period_s=T)
            row.append(_cell(r))
        print(f"{T:6.2f} {gain:5.1f} {gain * T:6.3f} | {row[0]:>8s} {row[1]:>8s}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument("--cases", nargs="*", metavar="SCENARIO", help=f"default: {', '.join(CASE_SCENARIOS)}")
    ap.add_argument("--causes", action="store_true")
    ap.add_argument("--sweep", action="store_true")
    args = ap.parse_args()
    if args.cases is not None:
        cases(args.cases or list(CASE_SCENARIOS))
    elif args.causes:
        causes()
    elif args.sweep:
        sweep()
    else:
        timings(args.repeat, args.ticks)


if __name__ == "__main__":
    main()
