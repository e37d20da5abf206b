"""The fault suite's collision cases: a simulated cell whose servo goal lies where a part of the arm
would hit something, so the safety filter's collision stage (servo/safety/collision.py) must stop it.

- `camera-to-table`: a camera with a long lens and a goal 12 cm above the tag, which sits on the table:
  the lens is driven down onto the table.
- `elbow-to-fixture`: a fixture placed across the path the elbow takes from the start to the goal (the
  TCP stays well inside its workspace box, so only the collision stage can stop it).
- `wrist-to-base`: the tag on a bracket beside the shoulder, seen by the arm folded back over itself:
  closing in on it folds the wrist onto the shoulder.

Each run is judged from the emulator's own joint angles (EmulatorLink.state()["q"], sampled every few
milliseconds in a thread of the suite): the distance of every checked pair over the whole run, by our
closed-form distances and independently by MuJoCo's mj_geomDistance on the simulated cell's scene, must
stay at or above the clearance, and the run must end in safety:collision-ahead naming the right pair.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from vservo.daemon.app.cell import Wrappers, X_EC_of, sim_initial_q
from vservo.daemon.config import Config, emulated_model, load_config
from vservo.servo.collision.distance import segment_box
from vservo.servo.collision.model import CollisionModel, arm_shapes, collision_model
from vservo.servo.collision.shapes import Body, BoxShape, CapsuleShape, CellShapes, Obstacle, PlaneShape
from vservo.servo.errors import HardwareError
from vservo.servo.kinematics import get_model
from vservo.servo.se3 import inv
from vservo.servo.stop_reason import StopCode
from vservo.sim_backends.harness.faults.suite import EmulatorSampler
from vservo.sim_backends.ur_emulator.link import EmulatorLink

COLLISION_CASES = ("camera-to-table", "elbow-to-fixture", "wrist-to-base")
WRIST = frozenset({"wrist_1", "wrist_2", "wrist_3", "camera", "tool"})
ELBOW = frozenset({"upper_arm", "forearm"})
# case -> (config overrides, the two sides the stopping pair must join)
CASES: dict[str, tuple[tuple[str, ...], tuple[frozenset[str], frozenset[str]]]] = {
    "camera-to-table": (("goal.camera_in_target.translation_m=[0, 0, 0.12]",
                         "sim.start_offset.translation_m=[0.01, -0.01, -0.12]",
                         "sim.start_offset.rotation_uthetadeg=[0, 0, 20]"),
                        (frozenset({"camera"}), frozenset({"table"}))),
    "elbow-to-fixture": (("sim.start_offset.translation_m=[0.04, -0.03, -0.12]",
                          "sim.start_offset.rotation_uthetadeg=[0, 0, 30]"),
                         (ELBOW, frozenset({"fixture"}))),
    # the tag on a bracket beside the shoulder, the arm folded back over itself to look at it
    "wrist-to-base": (("sim.target_in_base.translation_m=[0.1463, -0.2518, 0.3293]",
                       "sim.target_in_base.rotation_uthetadeg=[-15.999, -104.998, -57.122]",
                       "sim.home_q_deg=[-132.5, -75.7, -164.9, 120.1, 168.6, 0.0]",
                       "sim.start_offset.translation_m=[0, 0, -0.12]",
                       "sim.start_offset.rotation_uthetadeg=[0, 0, 0]"),
                      (WRIST, frozenset({"base", "shoulder"}))),
}
MAX_DURATION_S = 20.0
# the camera with a long lens (13 cm past the optical centre), in E
HOOD = Body(capsule=CapsuleShape((0.0, 0.05, -0.01), (0.0, 0.05, 0.15), 0.02))


@dataclass
class CollisionResult:
    case: str
    end_reason: str  # the run's stop label
    message: str  # its one line: the pair and its distance
    pair: tuple[str, str] | None  # the pair its stop reason names (StopReason.pair)
    right_pair: bool
    clearance_m: float
    min_distance_m: float  # over every checked pair and every sampled joint state (ours)
    min_distance_mujoco_m: float  # the same from MuJoCo's mj_geomDistance
    closest: tuple[str, str]  # the pair of min_distance_m
    samples: int
    tcp_in_box: bool  # the TCP stayed inside the workspace box (limits.workspace_min_m/max_m) throughout
    reasons: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return (self.end_reason == "safety:collision-ahead" and self.right_pair and self.tcp_in_box
                and min(self.min_distance_m, self.min_distance_mujoco_m) >= self.clearance_m)

    def to_json(self) -> dict:
        d = asdict(self)
        for k in ("min_distance_m", "min_distance_mujoco_m"):
            d[k] = round(d[k], 5)
        return {**d, "ok": self.ok}


def _goal_q(config: Config) -> np.ndarray | None:
    assert config.sim is not None
    X_BE = config.sim.target_in_base.matrix() @ config.goal.camera_in_target.matrix() @ inv(X_EC_of(config))
    return get_model(emulated_model(config)).ik(X_BE, sim_initial_q(config, config.sim))


def _stand(config: Config) -> Obstacle:
    """The block the tag lies on, from the table up to just under the tag."""
    assert config.sim is not None
    x, y, z = config.sim.target_in_base.translation_m
    top = z - 0.0005
    return Obstacle("target-stand", box=BoxShape((x, y, top / 2), (0.16, 0.16, top)))


def _fixture(config: Config) -> Obstacle:
    """A 10 cm box in the way of the elbow: ahead of the point of the upper arm or forearm that moves
    most from the start to the goal, 1 cm deep into its capsule at the goal and at least 5 cm from every
    elbow capsule at the start."""
    arm = get_model(emulated_model(config))
    assert config.sim is not None
    q0, qg = sim_initial_q(config, config.sim), _goal_q(config)
    if qg is None:
        raise HardwareError("collision case elbow-to-fixture: the goal has no joint solution")
    caps = [s for s in arm_shapes(arm) if s.name in ELBOW]
    half, t = np.full(3, 0.05), np.linspace(0.0, 1.0, 11)

    def world(q: np.ndarray) -> np.ndarray:  # (capsules, 2, 3)
        X = arm.joint_frames(q)
        return np.array([[X[s.link][:3, :3] @ p + X[s.link][:3, 3] for p in (s.a, s.b)] for s in caps])

    def gap(ends: np.ndarray, centre: np.ndarray) -> float:
        n = len(caps)
        d, _, _ = segment_box(ends[:, 0], ends[:, 1], np.tile(centre, (n, 1)), np.tile(np.eye(3), (n, 1, 1)),
                              np.tile(half, (n, 1)))
        return float(np.min(d - np.array([s.radius for s in caps])))

    start, goal = world(q0), world(qg)
    points = [(k, x) for k in range(len(caps)) for x in t]
    moved = lambda kx: np.linalg.norm(  # noqa: E731
        (goal[kx[0], 0] + kx[1] * (goal[kx[0], 1] - goal[kx[0], 0]))
        - (start[kx[0], 0] + kx[1] * (start[kx[0], 1] - start[kx[0], 0])))
    for k, x in sorted(points, key=moved, reverse=True):
        p0 = start[k, 0] + x * (start[k, 1] - start[k, 0])
        p1 = goal[k, 0] + x * (goal[k, 1] - goal[k, 0])
        u = (p1 - p0) / np.linalg.norm(p1 - p0)
        lo, hi = 0.0, 0.5  # bisection on the box's offset past p1: 1 cm deep at the goal
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if gap(goal, p1 + mid * u) < -0.01 else (lo, mid)
        centre = p1 + hi * u
        if gap(start, centre) >= 0.05:
            return Obstacle("fixture", box=BoxShape(tuple(centre.tolist()), tuple((2 * half).tolist())))
    raise HardwareError("collision case elbow-to-fixture: no place for the fixture between start and goal")


def case_config(config: Config, overrides: list[str], name: str) -> Config:
    """The suite's config with the case's goal, start and cell."""
    if name not in CASES:
        raise ValueError(f"unknown collision case {name!r}; known: {', '.join(COLLISION_CASES)}")
    extra, _ = CASES[name]
    case = load_config(config.source, [*overrides, *extra, f"loop.max_duration_s={MAX_DURATION_S:g}"])
    table = Obstacle("table", plane=PlaneShape((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)))
    if name == "camera-to-table":  # the tag lies on the table itself
        assert case.sim is not None
        z = case.sim.target_in_base.translation_m[2] - 0.0005
        cell = CellShapes(obstacles=(Obstacle("table", plane=PlaneShape((0.0, 0.0, z), (0.0, 0.0, 1.0))),),
                          camera_body=HOOD)
    elif name == "elbow-to-fixture":
        cell = CellShapes(obstacles=(table, _stand(case), _fixture(case)),
                          camera_body=config.cell.camera_body)
    else:  # the tag's bracket is not modelled: it is out of the arm's way
        cell = CellShapes(obstacles=(table,), camera_body=config.cell.camera_body)
    return replace(case, cell=cell)


class JointSampler(EmulatorSampler):
    """The emulator's joint angles (rad) every `period_s`, in a thread."""

    name = "collision-sampler"

    def __init__(self, link: EmulatorLink, period_s: float = 0.004) -> None:
        super().__init__(link, period_s)
        self.samples: list[np.ndarray] = []

    def sample(self, state: dict) -> None:
        self.samples.append(np.asarray(state["q"], dtype=float))


def mujoco_min_distance(config: Config, model: CollisionModel, qs: list[np.ndarray]) -> float:
    """The least distance of the model's pairs over qs by MuJoCo's own collision distance, on the
    simulated cell's scene (its body tree places the shapes)."""
    import mujoco

    from vservo.sim_backends import ur5e_mjcf

    m = ur5e_mjcf.load_model(ur5e_mjcf.Scene(arm=model.arm, cell=config.cell))
    m.opt.ccd_tolerance, m.opt.ccd_iterations = 1e-12, 1000
    data = mujoco.MjData(m)
    ids = [(m.geom(f"{ur5e_mjcf.COLLISION_PREFIX}{a}").id, m.geom(f"{ur5e_mjcf.COLLISION_PREFIX}{b}").id)
           for a, b in model.keys]
    best = np.inf
    for q in qs:
        ur5e_mjcf.set_joints(m, data, q)
        best = min(best, min(mujoco.mj_geomDistance(m, data, g1, g2, 1.0, None) for g1, g2 in ids))
    return float(best)


def run_case(suite, name: str, max_samples: int = 3000) -> CollisionResult:
    """One collision case on the suite's emulator (FaultSuite: its link, overrides and run wiring)."""
    from vservo.sim_backends.harness.faults.suite import _ServoRun

    config = case_config(suite.config, suite.overrides, name)
    assert config.sim is not None
    suite.heal()
    suite.link.set_q(sim_initial_q(config, config.sim))
    time.sleep(0.1)
    run = _ServoRun(config, suite.supervised, Wrappers(), name)
    with JointSampler(suite.link) as sampler:
        run.thread.start()
        run.thread.join(timeout=config.loop.max_duration_s + 30.0)
        time.sleep(0.5)  # the arm brakes to rest: that is part of the run too
    arm = get_model(emulated_model(config))
    model = collision_model(emulated_model(config), config.cell, config.limits.clearance_m)
    qs = sampler.samples
    lo, hi = np.array(config.limits.workspace_min_m), np.array(config.limits.workspace_max_m)
    inside = all(bool(np.all((lo <= p) & (p <= hi))) for p in (arm.fk(q)[:3, 3] for q in qs))
    d = np.array([model.distances(q).d for q in qs]) if qs else np.full((1, len(model.pairs)), np.inf)
    k_sample, k_pair = np.unravel_index(int(np.argmin(d)), d.shape)
    step = max(1, len(qs) // max_samples)
    theirs = mujoco_min_distance(config, model, qs[::step]) if qs else np.inf
    message = run.summary.stop_message if run.summary else str(run.error)
    stops = [why for _, why in (run.loop.stops if run.loop else [])
             if why.code is StopCode.SAFETY_COLLISION_AHEAD]
    pair = stops[0].pair if stops else None
    side_a, side_b = CASES[name][1]
    right = pair is not None and ((pair[0] in side_a and pair[1] in side_b) or
                                  (pair[1] in side_a and pair[0] in side_b))
    return CollisionResult(
        case=name, end_reason=run.end_reason("run still going"), message=message, pair=pair, right_pair=right,
        clearance_m=config.limits.clearance_m, min_distance_m=float(d[k_sample, k_pair]),
        min_distance_mujoco_m=theirs, closest=model.names[k_pair], samples=len(qs), tcp_in_box=inside,
        reasons=[why.label for _, why in (run.loop.stops if run.loop else [])])
