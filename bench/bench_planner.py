"""The planner of 002_26c9a03aa09f40ed.txt: planning time for N = 500 and 800 waypoints (known and
unknown target, on mezouar-planar-large; the issue's target is < 0.5 s on one core), spline evaluation
per tick (target < 50 µs) and one step of the `planned` tracking law. Printed, not asserted.
Run: .venv/bin/python bench/bench_planner.py [--repeat R] [--ticks K]"""

from __future__ import annotations

import argparse
import time

from vservo.servo.laws.planned import PlannedIBVS
from vservo.servo.planning.planner import PlannerConfig, plan_known, plan_unknown
from vservo.servo.planning.trajectory import ImageTrajectory
from vservo.sim_backends.harness.perf import planner_case
from vservo.sim_backends.scenario import RunConfig, _Sensor, goal_of


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--ticks", type=int, default=20000)
    args = ap.parse_args()
    sc, X_CT, X_DT, p_i, p_s = planner_case()
    print(f"{'target':8s} {'N':>5s} {'waypoints':>9s} {'s/plan':>8s}")
    plan = None
    for target in ("known", "unknown"):
        for n in (500, 800):
            cfg = PlannerConfig(waypoints=n, target=target)
            t0 = time.perf_counter()
            for _ in range(args.repeat):
                if target == "known":
                    plan = plan_known(sc.camera, X_CT, X_DT, sc.points_T, cfg)
                else:
                    plan = plan_unknown(sc.camera, p_i, p_s, cfg)
            s = (time.perf_counter() - t0) / args.repeat
            print(f"{target:8s} {n:5d} {len(plan.t):9d} {s:8.3f}")
    tr = ImageTrajectory(plan)
    ts = [tr.duration * k / args.ticks for k in range(args.ticks)]
    t0 = time.perf_counter()
    for t in ts:
        tr.at(t)
    print(f"spline evaluation (s*, ds*/dt, Z*): {(time.perf_counter() - t0) / args.ticks * 1e6:.1f} µs/tick")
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

if __name__ == "__main__":
    main()
