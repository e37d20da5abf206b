"""`vservo bench perf`: per-stage timings (median and p99, µs) of the control step and its neighbours,
each as a ratio to a plain-numpy IBVS step timed in the same run (interleaved call by call, so the load
of a shared machine slows both alike).

Stages: every law's step on a 4-corner view through a distorted camera, the safety filter (free motion,
near the wrist singularity, at a workspace wall; with collision checks on a UR5e with a tool, a camera
and five obstacles, free and near the table, each also as a ratio to the filter without them), the IPPE
pose choice, the pipeline tick without
detection, tag detection full-frame and with ROI tracking at 640x480 and 1280x800 on rendered frames
(with the corner error against the ground truth), the planner's stages when the project has a planner,
and the frame-capture → speedL latency of the simulated cell (emulator + rendered camera).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from vservo.servo.camera import PinholeCamera
from vservo.servo.laws.base import Goal, Observation
from vservo.servo.robot_state import RobotState
from vservo.servo.se3 import exp_so3, make_pose, transform_points

if TYPE_CHECKING:
    from vservo.daemon.loop import TickInfo

log = logging.getLogger(__name__)

TAG = np.array([[-0.05, 0.05, 0], [0.05, 0.05, 0], [0.05, -0.05, 0], [-0.05, -0.05, 0]])
BENCH_CAMERA = PinholeCamera(600.0, 600.0, 319.5, 239.5, 640, 480, dist=(-0.1, 0.02, 0.0, 0.0, 0.0))
DETECT_SIZES = ((640, 480), (1280, 800))


@dataclass
class StageResult:
    stage: str
    median_us: float | None
    p99_us: float | None
    ratio_to_numpy_ibvs: float | None
    # the reference's median beside this stage (how loaded the machine was), corner error, counts, or
    # why the stage was skipped
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        r = {"stage": self.stage, "median_us": _round(self.median_us), "p99_us": _round(self.p99_us),
             "ratio_to_numpy_ibvs": _round(self.ratio_to_numpy_ibvs, 3)}
        r.update(self.extra)
        return r


def _round(v: float | None, digits: int = 1) -> float | None:
    return None if v is None else round(float(v), digits)


# --- the reference ------------------------------------------------------------------------------------


def numpy_ibvs(xy: np.ndarray, Z: np.ndarray, xy_star: np.ndarray, gain: float = 0.5) -> np.ndarray:
    """The plain-numpy IBVS step the figures are relative to: V = −λ L⁺ (s − s*) on normalised points
    with the interaction matrix at the current points (000_95bdf1f8cc59db75.txt eqs. (1)–(3)); no
    undistortion, no checks, no diagnostics."""
    x, y = xy[:, 0], xy[:, 1]
    iz = 1.0 / Z
    zero = np.zeros_like(x)
    L = np.stack([np.stack([-iz, zero, x * iz, x * y, -(1 + x * x), y], axis=1),
                  np.stack([zero, -iz, y * iz, 1 + y * y, -x * y, -x], axis=1)], axis=1).reshape(-1, 6)
    return -gain * np.linalg.pinv(L) @ (xy - xy_star).ravel()


# --- timing -------------------------------------------------------------------------------------------


class Timer:
    """Times stages against the reference, call by call interleaved."""

    def __init__(self, reference: Callable[[], object], calls: int) -> None:
        self.reference = reference
        self.calls = calls

    def time(self, name: str, fn: Callable[[], object], calls: int | None = None,
             **extra: Any) -> StageResult:
        n = calls or self.calls
        fn()
        self.reference()  # warm
        t_fn, t_ref = np.empty(n), np.empty(n)
        clock = time.perf_counter_ns
        for k in range(n):
            t0 = clock()
            fn()
            t1 = clock()
            self.reference()
            t2 = clock()
            t_fn[k], t_ref[k] = t1 - t0, t2 - t1
        med, ref = float(np.median(t_fn)) / 1e3, float(np.median(t_ref)) / 1e3
        return StageResult(name, med, float(np.percentile(t_fn, 99)) / 1e3, med / ref,
                           {"ref_median_us": round(ref, 1), **extra})

    def reference_us(self, calls: int) -> list[float]:
        """`calls` timings (µs) of the reference, now."""
        out = []
        for _ in range(calls):
            t0 = time.perf_counter_ns()
            self.reference()
            out.append((time.perf_counter_ns() - t0) / 1e3)
        return out

    def samples(self, name: str, samples_us: list[float], ref_us: list[float] | None = None,
                **extra: Any) -> StageResult:
        """A stage timed elsewhere (samples in µs), against reference timings taken beside it (or now)."""
        if not samples_us:
            return skipped(name, "no samples")
        ref = float(np.median(ref_us or self.reference_us(200)))
        med = float(np.median(samples_us))
        return StageResult(name, med, float(np.percentile(samples_us, 99)), med / ref,
                           {"ref_median_us": round(ref, 1), **extra})


def skipped(name: str, why: str) -> StageResult:
    return StageResult(name, None, None, None, {"skipped": why})


# --- the stages ---------------------------------------------------------------------------------------


def bench_view() -> tuple[Observation, Goal]:
    """A tilted, rotated view of a 10 cm tag at 0.5 m, and the frontal goal at 0.4 m."""
    cam = BENCH_CAMERA
    X_DT = make_pose(np.eye(3), [0.0, 0.0, 0.4])
    X_CT = make_pose(exp_so3([0.1, -0.2, 0.6]), [0.03, -0.02, 0.5])
    p, p_s = transform_points(X_CT, TAG), transform_points(X_DT, TAG)
    return Observation(cam.project(p), cam, p[:, 2], X_CT), Goal(cam.project(p_s), p_s[:, 2], X_DT)


def reference_call() -> Callable[[], object]:
    obs, goal = bench_view()
    p = transform_points(obs.X_CT, TAG)
    p_s = transform_points(goal.X_DT, TAG)
    xy, Z, xy_s = p[:, :2] / p[:, 2:], p[:, 2].copy(), p_s[:, :2] / p_s[:, 2:]
    return lambda: numpy_ibvs(xy, Z, xy_s)


def law_stages(timer: Timer) -> Iterator[StageResult]:
    from vservo.servo.laws.registry import LAW_NAMES, make_law

    obs, goal = bench_view()
    for name in LAW_NAMES:
        try:
            law = make_law(name)
            law.step(obs, goal)
        except Exception as exc:  # a law that needs more than a view (a planner's tracker)
            yield skipped(f"law:{name}", f"cannot step on a single view: {exc}")
            continue
        yield timer.time(f"law:{name}", lambda law=law: law.step(obs, goal))
    # the same view through a distortion-free camera (rectified images, the sim cell): no undistortion
    cam = replace(obs.camera, dist=(0.0,) * 5)
    plain = Observation(obs.points_px, cam, obs.depths_m, obs.X_CT)
    law = make_law("ibvs")
    yield timer.time("law:ibvs:no-distortion", lambda: law.step(plain, goal))


def state(q: np.ndarray, p: np.ndarray | None = None) -> RobotState:
    """A UR5e's robot state at rest at joint angles q (rad), its TCP moved to p (m, in B) when given."""
    from vservo.servo import ur5e

    X = ur5e.fk(q)
    if p is not None:
        X[:3, 3] = p
    return RobotState(q=q, qd=np.zeros(6), X_BE=X, V_B=np.zeros(6), timestamp=0.0, t_received=0.0)


def safety_stages(timer: Timer) -> Iterator[StageResult]:
    from vservo.servo import ur5e
    from vservo.servo.safety import SafetyFilter, SafetyLimits

    home = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    near_wrist = np.r_[home[:4], 0.35, 0.0]  # cond(J) ≈ 23: the singularity slow-down acts
    V = np.array([0.1, -0.05, 0.02, 0.0, 0.1, 0.2])
    cases = {
        "free-motion": (state(home), V),
        "near-singularity": (state(near_wrist), -ur5e.jacobian(near_wrist) @ np.r_[0, 0, 0, 0, 0.05, 0]),
        "at-a-wall": (state(home, np.array([0.85, 0.0, 0.3])), V),
    }
    for name, (rs, twist) in cases.items():
        f = SafetyFilter(SafetyLimits())
        ticks = iter(range(10**9))

        def tick(f: SafetyFilter = f, rs: RobotState = rs, twist: np.ndarray = twist,
                 ticks: Iterator[int] = ticks) -> object:
            return f.apply(twist, rs, next(ticks) / 30.0)

        yield timer.time(f"safety:{name}", tick)
    yield from collision_stages(timer, state, home, V)


def bench_cell():
    """The collision benchmark's cell: a table, the target's stand, a fixture, a post and a wall; a
    12 cm tool and a camera housing on the flange (all capsules and planes but the two boxes)."""
    from vservo.servo.collision.shapes import Body, BoxShape, CapsuleShape, CellShapes, Obstacle, PlaneShape

    return CellShapes(
        obstacles=(Obstacle("table", plane=PlaneShape((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))),
                   Obstacle("target-stand", box=BoxShape((-0.45, -0.15, 0.05), (0.16, 0.16, 0.1))),
                   Obstacle("fixture", box=BoxShape((0.3, 0.3, 0.2), (0.1, 0.1, 0.4))),
                   Obstacle("post", capsule=CapsuleShape((-0.3, 0.4, 0.0), (-0.3, 0.4, 0.6), 0.03)),
                   Obstacle("wall", plane=PlaneShape((0.0, -0.7, 0.0), (0.0, 1.0, 0.0)))),
        tool=Body(capsule=CapsuleShape((0.0, 0.0, 0.0), (0.0, 0.0, 0.12), 0.02)),
        camera_body=Body(capsule=CapsuleShape((-0.03, 0.05, 0.005), (0.03, 0.05, 0.005), 0.018)))


def collision_stages(timer: Timer, state: Callable, home: np.ndarray, V: np.ndarray) -> Iterator[StageResult]:
    """`safety:collision` (free motion) and `safety:collision:near-table` (the tool 25 mm above a table
    raised under it, sinking): the filter with the collision stage, each with its ratio to the same
    filter without it on the same state and twist, timed interleaved."""
    from vservo.servo import ur5e
    from vservo.servo.collision.model import CollisionModel
    from vservo.servo.collision.shapes import CellShapes, Obstacle, PlaneShape
    from vservo.servo.safety import SafetyFilter, SafetyLimits

    limits = SafetyLimits()
    cell = bench_cell()
    tool_tip = ur5e.fk(home)[2, 3] - 0.12 - 0.02
    near = CellShapes(obstacles=(Obstacle("table", plane=PlaneShape((0.0, 0.0, tool_tip - 0.025),
                                                                    (0.0, 0.0, 1.0))), *cell.obstacles[1:]),
                      tool=cell.tool, camera_body=cell.camera_body)
    sink = np.array([0.05, 0.0, -0.05, 0.0, 0.0, 0.1])
    for name, shapes, twist in (("safety:collision", cell, V), ("safety:collision:near-table", near, sink)):
        model = CollisionModel(ur5e.UR5E, shapes, limits.clearance_m)
        with_checks, without = SafetyFilter(limits, ur5e.jacobian, model), SafetyFilter(limits, ur5e.jacobian)
        rs = state(home)

        def ticker(f: SafetyFilter, rs: RobotState = rs, twist: np.ndarray = twist) -> Callable[[], object]:
            ticks = iter(range(10**9))
            return lambda: f.apply(twist, rs, next(ticks) / 30.0)

        timed = timer.time(name, ticker(with_checks), pairs=len(model.pairs), obstacles=len(shapes.obstacles))
        # the ratio from the two filters timed call by call interleaved: a drift of the machine's speed
        # during the run moves both
        paired = Timer(ticker(without), timer.calls).time(name, ticker(with_checks))
        timed.extra["ratio_to_filter_without"] = round(paired.ratio_to_numpy_ibvs, 2)
        timed.extra["filter_without_us"] = round(paired.extra["ref_median_us"], 1)
        yield timed


def pose_choice_stage(timer: Timer) -> StageResult:
    from vservo.drivers.apriltag_cv import tag_poses_CT
    from vservo.servo.estimation import PoseSelector

    obs, _ = bench_view()
    poses, errors = tag_poses_CT(obs.points_px, 0.1, obs.camera)
    sel = PoseSelector()
    return timer.time("pose-choice", lambda: sel.choose(poses, errors))


class _FixedDetector:
    """A detector that returns one precomputed detection (the tick without the image work)."""

    def __init__(self, detection: Any) -> None:
        self.detection = detection

    def detect(self, frame: Any) -> Any:
        from vservo.drivers.interfaces import Detections

        return Detections(frame.seq, frame.t_capture, [self.detection])


def pipeline_tick_stage(timer: Timer) -> StageResult:
    """Pipeline.tick of the demo cell's config on a fixed detection of a tag 5° and 2 cm off the goal."""
    from vservo.config import shipped
    from vservo.daemon.app.cell import law_from_config, make_safety, pipeline_settings
    from vservo.daemon.config import load_config
    from vservo.daemon.pipeline import Pipeline
    from vservo.drivers.apriltag_cv import tag_corners_T, tag_poses_CT
    from vservo.drivers.interfaces import Detection, Frame
    from vservo.servo import ur5e
    from vservo.servo.robot_state import RobotState
    from vservo.servo.se3 import inv

    config = load_config(str(shipped("sim.yaml")), [])
    settings = pipeline_settings(config)
    cam = PinholeCamera.from_fovy(config.camera.width, config.camera.height, np.deg2rad(60.0))
    X_CT = make_pose(exp_so3([0.0, 0.0, np.deg2rad(5.0)]), [0.02, 0.0, 0.0]) @ inv(settings.X_TD)
    corners = cam.project(transform_points(X_CT, tag_corners_T(settings.tag_size_m)))
    poses, errors = tag_poses_CT(corners, settings.tag_size_m, cam)
    det = Detection(settings.tag_id, corners, poses, errors)
    pipeline = Pipeline(_FixedDetector(det), law_from_config(config), make_safety(config), settings)
    q = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    rs = RobotState(q=q, qd=np.zeros(6), X_BE=ur5e.fk(q), V_B=np.zeros(6), timestamp=0.0, t_received=0.0)
    image = np.zeros((cam.height, cam.width), np.uint8)
    period = 1.0 / config.camera.rate_hz
    k = iter(range(10**9))

    def tick() -> None:
        i = next(k)
        frame = Frame(image=image, t_capture=i * period, seq=i, camera=cam)
        pipeline.tick(frame, rs, i * period + 1e-3)

    return timer.time("pipeline-tick", tick)


def detection_stages(timer: Timer, frames: int) -> Iterator[StageResult]:
    """Full-frame and ROI detection on a rendered sequence (the tag drifting and turning as seen at
    120 fps), with the corner RMS against the projected ground truth."""
    try:
        from vservo.sim_backends import ur5e_mjcf
        from vservo.sim_backends.sim_camera import SimCamera
    except Exception as exc:
        for w, h in DETECT_SIZES:
            for mode in ("full", "roi"):
                yield skipped(f"detect:{w}x{h}:{mode}", f"no renderer: {exc}")
        return
    from vservo.drivers.apriltag_cv import ArucoTagDetector, tag_corners_T
    from vservo.drivers.tag_roi import RoiTagDetector
    from vservo.servo.ur5e import fk

    for w, h in DETECT_SIZES:
        q = ur5e_mjcf.Q_VIEW.copy()
        cam = SimCamera(lambda q=q: q, width=w, height=h, tag_size_m=0.1, rate_hz=1e6)
        try:
            X_BC = fk(q) @ cam.X_EC
            shots = []
            for k in range(frames):
                R = np.diag([1.0, -1.0, -1.0]) @ exp_so3([0.2 + 0.004 * k, -0.1, 0.3 + 0.01 * k])
                X_CT = make_pose(R, [0.01 + 0.0006 * k, -0.01, 0.4 - 0.001 * k])
                cam.set_tag_pose(X_BC @ X_CT)
                frame = replace(cam.read(timeout=5.0), t_capture=k / 120.0, seq=k)
                shots.append((frame, cam.camera.project(transform_points(X_CT, tag_corners_T(0.1)))))
        finally:
            cam.close()
        for mode in ("full", "roi"):
            det = ArucoTagDetector(tag_size_m=0.1)
            if mode == "roi":
                det = RoiTagDetector(det, tag_id=0)
            us, ref_us, rms, missed = [], [], [], 0
            for frame, truth in shots:
                t0 = time.perf_counter_ns()
                tag = det.detect(frame).find(0)
                us.append((time.perf_counter_ns() - t0) / 1e3)
                ref_us += timer.reference_us(5)  # interleaved, as for the other stages
                if tag is None:
                    missed += 1
                else:
                    rms.append(float(np.sqrt(np.mean(np.sum((tag.corners - truth) ** 2, axis=1)))))
            extra = {"corner_rms_px": round(float(np.mean(rms)), 4) if rms else None,
                     "corner_rms_max_px": round(float(np.max(rms)), 4) if rms else None,
                     "frames": frames, "missed": missed}
            if mode == "roi":
                extra["windows"] = det.stats.window
            yield timer.samples(f"detect:{w}x{h}:{mode}", us, ref_us, **extra)


def planner_case(name: str = "mezouar-planar-large.yaml"):
    """The planner's benchmark case: (scenario, X_CT initial, X_DT, initial pixels, desired pixels)."""
    from vservo.servo.se3 import inv
    from vservo.sim_backends.scenario import SCENARIO_DIR, load_scenario

    sc = load_scenario(SCENARIO_DIR / name)
    X_CT, X_DT = inv(sc.X_TC_initial), inv(sc.X_TC_desired)
    p_i = sc.camera.project(transform_points(X_CT, sc.points_T))
    p_s = sc.camera.project(transform_points(X_DT, sc.points_T))
    return sc, X_CT, X_DT, p_i, p_s


def planner_stages(timer: Timer) -> Iterator[StageResult]:
    """The planner of 002 on mezouar-planar-large: one plan of N = 500 waypoints, known and unknown
    target (a handful of calls: each takes a fraction of a second), and one evaluation of the C² image
    trajectory, as the `planned` law does every tick (bench/bench_planner.py has N = 800 too)."""
    from vservo.servo.planning.planner import PlannerConfig, plan_known, plan_unknown
    from vservo.servo.planning.trajectory import ImageTrajectory

    sc, X_CT, X_DT, p_i, p_s = planner_case()
    cfg = PlannerConfig(waypoints=500)
    yield timer.time("planner:plan-known-N500", lambda: plan_known(sc.camera, X_CT, X_DT, sc.points_T, cfg),
                     calls=5)
    unknown = PlannerConfig(waypoints=500, target="unknown")
    yield timer.time("planner:plan-unknown-N500", lambda: plan_unknown(sc.camera, p_i, p_s, unknown),
                     calls=5)
    trajectory = ImageTrajectory(plan_known(sc.camera, X_CT, X_DT, sc.points_T, cfg))
    times = iter(np.resize(np.linspace(0.0, trajectory.duration, 997), 10**6))
    yield timer.time("planner:spline-eval", lambda: trajectory.at(float(next(times))))


# the fast loop: a camera on its own clock at 120 Hz, the ROI tracker
FAST_CELL = ["camera.rate_hz=120", "sim.camera_timing=free-running", "camera.roi_tracking=true"]


def cell_stages(timer: Timer, host: str, seconds: float, overrides: list[str]) -> Iterator[StageResult]:
    """The simulated cell as shipped (30 Hz, frames rendered on demand), then the fast loop (FAST_CELL)
    with the renderer in its own process (the default) and, beside it for the ratio, in a thread of the
    daemon's process; `overrides` apply to every run, after FAST_CELL's."""
    yield from cell_latency_stages(timer, host, seconds, overrides, "e2e:frame-to-speedL")
    fast = "e2e:frame-to-speedL:120hz"
    yield from cell_latency_stages(timer, host, seconds, [*FAST_CELL, *overrides], fast)
    yield from cell_latency_stages(timer, host, seconds, [*FAST_CELL, "sim.render_process=false", *overrides],
                                   f"{fast}-render-in-loop-process")


def cell_latency_stages(timer: Timer, host: str, seconds: float, overrides: list[str],
                        name: str) -> Iterator[StageResult]:
    """One run of the simulated cell (emulator, rendered camera, the real ur-rtde client): frame capture
    → speedL latency per tick (TickInfo.latency_s of the live loop, daemon/loop.py), and `name` with
    "frame" made "read" for the loop's own share of it (TickInfo.processing_s: camera.read returned →
    speedL), which leaves out the camera's (the render's) part."""
    read_name = name.replace("frame-to", "read-to", 1)
    try:
        from vservo.config import shipped
        from vservo.daemon.app.cell import Cell
        from vservo.daemon.app.run import make_loop
        from vservo.daemon.config import load_config
        from vservo.daemon.state_machine import State, StateMachine

        config = load_config(str(shipped("sim.yaml")), [
            "sim.emulator.start=true", f"robot.host={host}", f"loop.max_duration_s={seconds}", *overrides])
    except Exception as exc:
        yield skipped(name, f"no simulated cell: {exc}")
        return
    ticks: list[TickInfo] = []
    try:
        with Cell(config) as cell:
            sm = StateMachine()
            sm.transition(State.CONNECTING, "bench perf")
            sm.transition(State.READY, "connected")
            summary = make_loop(cell.parts, config, sm, threading.Event(), on_tick=ticks.append).run()
    except Exception as exc:  # no emulator (ports taken, no ur-rtde), no renderer
        yield skipped(name, f"the simulated cell did not run: {exc}")
        return
    intervals = np.diff([info.t for info in ticks]) * 1e3
    if not intervals.size:
        yield skipped(name, f"the run ended after {len(ticks)} tick(s): {summary.stop_reason}")
        return
    latencies = [info.latency_s * 1e6 for info in ticks if info.latency_s is not None]
    fast_camera = config.sim.camera_timing == "free-running"
    yield timer.samples(name, latencies, ticks=len(latencies), frames_read=summary.extra["frames_read"],
                        frames_dropped=summary.extra["frames_dropped"], stop_reason=str(summary.stop_reason),
                        camera_timing=config.sim.camera_timing,
                        render_process=bool(config.sim.render_process and fast_camera),
                        rate_hz=config.camera.rate_hz,
                        achieved_hz=round(len(intervals) / float(np.sum(intervals)) * 1e3, 1),
                        tick_interval_ms_p99=round(float(np.percentile(intervals, 99)), 2))
    shares = [info.processing_s * 1e6 for info in ticks if info.processing_s is not None]
    yield timer.samples(read_name, shares, ticks=len(shares))


def run(calls: int = 2000, frames: int = 30, cell: bool = True, host: str = "127.0.0.78",
        cell_seconds: float = 6.0, cell_overrides: list[str] | None = None,
        only: str | None = None) -> list[StageResult]:
    """Every stage (those whose name starts with `only`, when given)."""
    timer = Timer(reference_call(), calls)
    groups: list[tuple[str, Callable[[], Iterator[StageResult]]]] = [
        ("law", lambda: law_stages(timer)),
        ("safety", lambda: safety_stages(timer)),
        ("pose-choice", lambda: iter([pose_choice_stage(timer)])),
        ("pipeline-tick", lambda: iter([pipeline_tick_stage(timer)])),
        ("detect", lambda: detection_stages(timer, frames)),
        ("planner", lambda: planner_stages(timer)),
        ("e2e", lambda: cell_stages(timer, host, cell_seconds, cell_overrides or [])
                 if cell else iter([skipped("e2e:frame-to-speedL", "--no-cell")])),
    ]
    results = [timer.time("numpy-ibvs-reference", timer.reference)]
    for prefix, stages in groups:
        if only and not (prefix.startswith(only) or only.startswith(prefix)):
            continue
        for r in stages():
            if not only or r.stage.startswith(only) or only.startswith(prefix):
                results.append(r)
                log.info("%s", r.to_json())
    return results


if __name__ == "__main__":  # python perf.py [STAGE_PREFIX] [CALLS]: JSON lines, no cell (side-by-side runs)
    import json
    import sys

    prefix = sys.argv[1] if len(sys.argv) > 1 else None
    for r in run(calls=int(sys.argv[2]) if len(sys.argv) > 2 else 2000, cell=False, only=prefix):
        print(json.dumps(r.to_json()), flush=True)
