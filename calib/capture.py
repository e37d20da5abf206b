"""CMM-style capture: the arm carries the camera through a 3-D grid of poses around a fixed tag (or, for a
fixed camera, the tag on its flange through the same grid in front of the camera)
(docs/facts/calibration-notes.md: "the robot arm plays the CMM"), every pose checked against the
safety limits before any motion; at each pose it settles, captures several frames, detects, and
appends one line to the dataset (calib/dataset.py), so an interrupted session resumes where it
stopped.

Only the seams of drivers/interfaces.py are used: `Robot.state()`, `Camera.read()`,
`Detector.detect()`, and a `Mover` through which twists go (the daemon's command channel behind its
safety filter)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from vservo.calib.dataset import Dataset, View
from vservo.calib.lattice import look_at
from vservo.drivers.interfaces import Camera, Detector, Robot
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import HardwareError, InputError
from vservo.servo.kinematics import MODELS, URModel
from vservo.servo.safety.limits import SafetyLimits
from vservo.servo.se3 import exp_so3, inv, log_so3, make_pose, transform_points
from vservo.servo.target import tag_corners_T
from vservo.servo.twist import saturate

Array = NDArray[np.float64]
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GridSpec:
    """Camera positions on a counts[0]×counts[1]×counts[2] grid spanning extent_m, centred
    standoff_m above the tag, each looking at the tag centre and rolled about its optical axis by
    ±roll_rad in turn (rotation diversity for the hand-eye)."""

    counts: tuple[int, int, int] = (3, 3, 2)
    extent_m: tuple[float, float, float] = (0.10, 0.10, 0.08)
    standoff_m: float = 0.30
    roll_rad: float = float(np.deg2rad(15.0))
    frames: int = 3
    settle_s: float = 0.3

    def to_dict(self) -> dict:
        return {"counts": list(self.counts), "extent_m": list(self.extent_m), "standoff_m": self.standoff_m,
                "roll_deg": float(np.rad2deg(self.roll_rad)), "frames": self.frames,
                "settle_s": self.settle_s}


def plan_poses(spec: GridSpec, X_BT: Array, X_EC: Array) -> list[Array]:
    """X_BE of every grid pose, snake order (short moves between neighbours)."""
    axes = [np.linspace(-e / 2, e / 2, n) if n > 1 else np.zeros(1)
            for n, e in zip(spec.counts, spec.extent_m, strict=True)]
    out, k, row = [], 0, 0
    for iz, z in enumerate(axes[2]):
        ys = axes[1] if iz % 2 == 0 else axes[1][::-1]
        for y in ys:
            xs = axes[0] if row % 2 == 0 else axes[0][::-1]
            row += 1
            for x in xs:
                eye = np.array([x, y, spec.standoff_m + z])  # in the tag frame: z out of the tag
                X_TC = look_at(eye, np.zeros(3), up=np.array([0.0, 1.0, 0.0]))
                roll = (0.0, spec.roll_rad, -spec.roll_rad)[k % 3]
                X_TC = X_TC @ make_pose(exp_so3([0.0, 0.0, roll]))
                out.append(X_BT @ X_TC @ inv(X_EC))
                k += 1
    return out


def plan_fixed_poses(spec: GridSpec, X_BC: Array, X_EM: Array) -> list[Array]:
    """X_BE of every grid pose for a fixed camera at X_BC and a target on the flange at X_EM: the target
    carried through the same poses relative to the camera as plan_poses gives the camera relative to a
    static target, X_CM = X_TC⁻¹, so X_BE = X_BC · X_TC⁻¹ · X_EM⁻¹."""
    return [X_BC @ inv(X_TC) @ inv(X_EM) for X_TC in plan_poses(spec, np.eye(4), np.eye(4))]


def check_plan(poses: list[Array], q_start: Array, limits: SafetyLimits, camera: PinholeCamera, X_EC: Array,
               X_BT: Array, tag_size_m: float, margin_px: float = 10.0,
               arm: URModel = MODELS["ur5e"], points_T: Array | None = None,
               fixed: tuple[Array, Array] | None = None) -> list[Array]:
    """Joint solutions (flange poses, IK of `arm`) of every pose, or InputError naming the first pose
    that breaks a limit:
    out of reach, a joint within the margin of its limit, the TCP outside the workspace box, or the
    tag (or every point of `points_T`, a board's corners) not fully inside the image. `fixed`: (X_BC,
    X_EM) of a fixed camera watching the target on the flange (X_EC and X_BT are then unused)."""
    lo, hi = np.asarray(limits.workspace_min_m), np.asarray(limits.workspace_max_m)
    qlo = np.asarray(limits.q_min_rad) + limits.joint_margin_rad
    qhi = np.asarray(limits.q_max_rad) - limits.joint_margin_rad
    corners = tag_corners_T(tag_size_m) if points_T is None else np.asarray(points_T, float)
    qs, q = [], np.asarray(q_start, float)
    for i, X_BE in enumerate(poses):
        where = f"calibration pose {i + 1} of {len(poses)}"
        p = X_BE[:3, 3]
        if np.any(p < lo) or np.any(p > hi):
            raise InputError(f"{where}: TCP {np.round(p, 3).tolist()} m is outside the workspace box; "
                             "shrink the grid or move the target")
        q_i = arm.ik(X_BE, q)
        if q_i is None:
            raise InputError(f"{where} is out of the arm's reach; shrink the grid or move the target")
        if np.any(q_i < qlo) or np.any(q_i > qhi):
            raise InputError(f"{where}: a joint comes within {np.rad2deg(limits.joint_margin_rad):.0f}° of "
                             "its limit")
        X_CT = inv(X_BE @ X_EC) @ X_BT if fixed is None else inv(fixed[0]) @ X_BE @ fixed[1]
        uv = camera.project(transform_points(X_CT, corners))
        if np.min(camera.border_margin(uv)) < margin_px:
            raise InputError(f"{where}: the tag would leave the image; reduce the grid extent or the roll")
        qs.append(q_i)
        q = q_i
    return qs


class Mover(Protocol):
    def send(self, V_B: Array) -> None:
        """Commands a base-frame twist (through the safety filter); raises SafetyStopError if it stops."""
        ...

    def stop(self, reason: str) -> None: ...


def pose_error(X_BE: Array, X_goal: Array) -> tuple[Array, Array]:
    """(p* − p, θu with R* = exp([θu]×) R), both in the base frame: the twist direction to the goal."""
    return X_goal[:3, 3] - X_BE[:3, 3], log_so3(X_goal[:3, :3] @ X_BE[:3, :3].T)


def approach_twist(e_p: Array, e_r: Array, limits: SafetyLimits, gain: float = 2.5,
                   decel_m_s2: float = 0.2, decel_rad_s2: float = 0.4) -> Array:
    """Proportional twist, capped by the speed limits and by a braking profile √(2 a |e|), the same
    scale on v and ω so the TCP moves along a straight line and a fixed rotation axis."""
    V = gain * np.concatenate([e_p, e_r])
    dp, dr = float(np.linalg.norm(e_p)), float(np.linalg.norm(e_r))
    cap_v = min(limits.max_linear_m_s, 0.15, np.sqrt(2 * decel_m_s2 * dp))
    cap_w = min(limits.max_angular_rad_s, np.deg2rad(30.0), np.sqrt(2 * decel_rad_s2 * dr))
    return saturate(V, float(cap_v), float(cap_w))[0]


def move_to(robot: Robot, mover: Mover, X_goal: Array, limits: SafetyLimits, tol_m: float = 1e-3,
            tol_rad: float = float(np.deg2rad(0.2)), timeout_s: float = 30.0, period_s: float = 0.02,
            stall_s: float = 1.5, clock: Callable[[], float] = time.monotonic) -> None:
    """Servo the TCP to X_goal. The tolerance is loose on purpose: the pose recorded is the one the
    robot reports after settling, not the planned one; so is stopping when the arm has crept no closer
    for `stall_s` within 10× the tolerance (tiny twists barely move a loaded controller)."""
    t0 = clock()
    best, t_best = np.inf, t0
    while True:
        e_p, e_r = pose_error(robot.state().X_BE, X_goal)
        err = max(np.linalg.norm(e_p) / tol_m, np.linalg.norm(e_r) / tol_rad)  # in tolerances
        now = clock()
        if err < 0.9 * best:
            best, t_best = err, now
        if err < 1.0 or (err < 10.0 and now - t_best > stall_s):
            mover.stop("calibration pose reached")
            return
        if now - t_best > stall_s:  # far away and not moving: restart the motion from standstill
            log.warning("the arm made no progress towards calibration pose for %.1f s; restarting", stall_s)
            mover.stop("no progress towards the calibration pose")
            time.sleep(0.2)
            t_best = clock()
        if now - t0 > timeout_s:
            mover.stop("calibration pose not reached")
            raise HardwareError(f"the arm did not reach a calibration pose within {timeout_s:.0f} s "
                                f"(still {1e3 * np.linalg.norm(e_p):.1f} mm and "
                                f"{np.rad2deg(np.linalg.norm(e_r)):.2f}° away)")
        mover.send(approach_twist(e_p, e_r, limits))
        time.sleep(period_s)


def settle(robot: Robot, settle_s: float, timeout_s: float = 5.0) -> None:
    """Waits settle_s after the arm reports standstill."""
    t_end = time.monotonic() + timeout_s
    while np.linalg.norm(robot.state().V_B) > 1e-4:
        if time.monotonic() > t_end:
            raise HardwareError("the arm did not come to rest at a calibration pose")
        time.sleep(0.01)
    time.sleep(settle_s)


def grab(camera: Camera, detector: Detector, frames: int, timeout_s: float = 2.0,
         on_frame: Callable[[int, np.ndarray], None] | None = None) -> tuple[dict[int, Array], float]:
    """Mean corners per tag id over the frames that saw it in every frame, and the RMS spread."""
    seen: dict[int, list[Array]] = {}
    for k in range(frames):
        frame = camera.read(timeout_s)
        if on_frame is not None:
            on_frame(k, frame.image)
        for d in detector.detect(frame).tags:
            seen.setdefault(d.tag_id, []).append(np.asarray(d.corners, float))
    tags = {tid: np.mean(c, axis=0) for tid, c in seen.items() if len(c) == frames}
    spread = [np.std(c, axis=0) for tid, c in seen.items() if len(c) == frames and frames > 1]
    return tags, float(np.sqrt(np.mean(np.square(spread)))) if spread else 0.0


def capture(robot: Robot, camera: Camera, detector: Detector, mover: Mover, dataset: Dataset,
            qs: list[Array], spec: GridSpec, limits: SafetyLimits, save_images: bool = False,
            progress: bool = True) -> dict:
    """Visits every planned pose not yet in the dataset. Returns counts for the report."""
    from tqdm import tqdm

    todo = [i for i in range(len(dataset.planned_X_BE)) if i not in dataset.done]
    missed = 0
    bar = tqdm(total=len(dataset.planned_X_BE), initial=len(dataset.planned_X_BE) - len(todo),
               desc="calibration poses", unit="pose", disable=not progress, leave=False)
    try:
        for i in todo:
            move_to(robot, mover, dataset.planned_X_BE[i], limits)
            settle(robot, spec.settle_s)
            on_frame = None
            if save_images:
                on_frame = _image_saver(dataset, i)
            tags, spread = grab(camera, detector, spec.frames, on_frame=on_frame)
            state = robot.state()
            if not tags:
                missed += 1
                log.warning("calibration pose %d: no tag seen in every frame; skipped", i + 1)
            else:
                dataset.append(View(i, state.X_BE, state.q, tags, spec.frames, spread))
            bar.update(1)
    except BaseException:
        mover.stop("calibration capture interrupted")
        raise
    finally:
        bar.close()
    return {"poses": len(dataset.planned_X_BE), "captured": len(dataset.views), "this_run": len(todo),
            "missed": missed}


def _image_saver(dataset: Dataset, index: int) -> Callable[[int, np.ndarray], None]:
    import cv2

    folder = dataset.root / "images"
    folder.mkdir(exist_ok=True)

    def save(k: int, image: np.ndarray) -> None:
        img = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        cv2.imwrite(str(folder / f"pose_{index:03d}_frame_{k}.png"), img)

    return save
