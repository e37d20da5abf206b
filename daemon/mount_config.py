"""The config's rules for where the camera is mounted (`camera.mount`, servo/mount.py): the keys of a fixed
camera only with one, the poses and the one goal it needs, and the laws and options it cannot serve."""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np

from vservo.drivers.tag_conventions import dictionary_size

if TYPE_CHECKING:
    from vservo.daemon.config import Config

MARKER_GOALS = ("marker_in_camera", "marker_in_base", "tool_in_part")
# laws whose command is not a function of the view alone: no eye-to-hand form (servo/mount.py)
NO_EYE_TO_HAND = {"planned": "plans the joint path of a camera on the flange"}
_MIN_DEPTH_M, _MAX_DEPTH_M = 0.05, 5.0


def _fixed_only_keys(config: Config) -> Iterator[str]:
    """The keys set that only a fixed camera reads."""
    for section, keys in (("camera", ("camera_in_base",)), ("target", ("marker_in_flange", "part_tag_id")),
                          ("goal", MARKER_GOALS), ("sim", ("camera_in_base", "marker_in_flange"))):
        obj = getattr(config, section)
        yield from (f"{section}.{k}" for k in keys if obj is not None and getattr(obj, k) is not None)


def marker_goal_problem(X_CM: np.ndarray) -> str | None:
    """Why a desired tool-marker pose in the camera frame cannot be seen, None when it can: its centre
    0.05..5 m ahead and its face (z out of the marker) turned to the camera."""
    p, normal = X_CM[:3, 3], X_CM[:3, 2]
    if not _MIN_DEPTH_M <= p[2] <= _MAX_DEPTH_M:
        return (f"puts the marker at z = {p[2]:g} m in the camera frame: it must be {_MIN_DEPTH_M:g}.."
                f"{_MAX_DEPTH_M:g} m in front of the camera")
    if float(normal @ p) >= 0.0:
        return "turns the marker's back to the camera (its z axis must point towards the camera)"
    return None


def _goal_problems(config: Config) -> Iterator[tuple[str, str]]:
    goal, camera = config.goal, config.camera
    given = [k for k in MARKER_GOALS if getattr(goal, k) is not None]
    if len(given) != 1:
        what = f"{len(given)} given ({', '.join(given)})" if given else "none given"
        yield "goal", (f"camera.mount fixed needs exactly one of {', '.join(MARKER_GOALS)}: {what}")
    if goal.camera_in_target != type(goal)().camera_in_target:
        yield "goal.camera_in_target", ("is the eye-in-hand goal; with camera.mount: fixed give "
                                        f"{', '.join(MARKER_GOALS)}")
    X_CM = None
    if goal.marker_in_camera is not None:
        X_CM, key = goal.marker_in_camera.matrix(), "goal.marker_in_camera"
    elif goal.marker_in_base is not None and camera.camera_in_base is not None:
        X_CM = np.linalg.inv(camera.camera_in_base.matrix()) @ goal.marker_in_base.matrix()
        key = "goal.marker_in_base"
    if X_CM is not None and (why := marker_goal_problem(X_CM)) is not None:
        yield key, why


def _part_problems(config: Config) -> Iterator[tuple[str, str]]:
    target, relative = config.target, config.goal.tool_in_part is not None
    if relative and target.part_tag_id is None:
        yield "target.part_tag_id", "required with goal.tool_in_part (the id of the part's marker)"
    if target.part_tag_id is None:
        return
    if not relative:
        yield "target.part_tag_id", "is read only with goal.tool_in_part"
    if target.board is not None:
        yield "target.board", "the relative task servoes one tool tag against the part's tag; not a board"
    elif target.part_tag_id == target.tag_id:
        yield "target.part_tag_id", f"{target.part_tag_id} is also target.tag_id (the tool's marker)"
    if target.part_tag_id >= (n := dictionary_size(target.family)):
        yield "target.part_tag_id", f"{target.part_tag_id} is not in {target.family} (ids 0..{n - 1})"
    if config.camera.roi_tracking:
        yield "camera.roi_tracking", "follows the tool's tag only; the relative task needs the part's too"


def mount_problems(config: Config) -> Iterator[tuple[str, str]]:
    """camera.mount's rules across sections, as (key, what is wrong)."""
    if config.camera.mount == "hand":
        for key in _fixed_only_keys(config):
            yield key, "is read only with camera.mount: fixed"
        return
    if config.camera.camera_in_base is None:
        yield "camera.camera_in_base", ("required with camera.mount: fixed (or a calibration file from "
                                        "`vservo calib handeye --mount fixed`)")
    if config.target.marker_in_flange is None:
        yield "target.marker_in_flange", ("required with camera.mount: fixed (or a calibration file from "
                                          "`vservo calib handeye --mount fixed`)")
    if config.law.name in NO_EYE_TO_HAND:
        yield "law.name", (f"{config.law.name!r} {NO_EYE_TO_HAND[config.law.name]}: it has no eye-to-hand "
                           "form; choose another law with camera.mount: fixed")
    if config.camera.stereo:
        yield "camera.stereo", "not with camera.mount: fixed (a fixed stereo pair is not supported)"
    if config.cell.camera_body is not None:
        yield "cell.camera_body", ("is the camera's housing on the flange; a fixed camera is not there: give "
                                   "what the flange carries (the marker's plate) as cell.tool")
    yield from _goal_problems(config)
    yield from _part_problems(config)



def fixed_poses(config: Config) -> tuple[np.ndarray, np.ndarray]:
    """(X_BC, X_EM) of a fixed camera as the config believes them (the check has made sure both are set)."""
    camera_in_base, marker_in_flange = config.camera.camera_in_base, config.target.marker_in_flange
    assert camera_in_base is not None and marker_in_flange is not None, "mount_problems lets none through"
    return camera_in_base.matrix(), marker_in_flange.matrix()


def sim_fixed_poses(config: Config) -> tuple[np.ndarray, np.ndarray]:
    """(X_BC, X_EM) of the simulated fixed camera as it really is: sim.camera_in_base and
    sim.marker_in_flange where given, else what the config believes."""
    X_BC, X_EM = fixed_poses(config)
    sim = config.sim
    if sim is not None and sim.camera_in_base is not None:
        X_BC = sim.camera_in_base.matrix()
    if sim is not None and sim.marker_in_flange is not None:
        X_EM = sim.marker_in_flange.matrix()
    return X_BC, X_EM


def desired_marker_in_camera(config: Config) -> np.ndarray | None:
    """X_CM*: the absolute goal's desired tool-marker pose in the camera frame; None in the relative task
    (its goal is made each tick from the part's pose)."""
    goal = config.goal
    if goal.marker_in_camera is not None:
        return goal.marker_in_camera.matrix()
    if goal.marker_in_base is not None:
        return np.linalg.inv(fixed_poses(config)[0]) @ goal.marker_in_base.matrix()
    return None


def desired_marker_in_part(config: Config) -> np.ndarray | None:
    """X_PM* = X_PE* · X_EM: the relative task's desired tool-marker pose in the part marker's frame."""
    if config.goal.tool_in_part is None:
        return None
    return config.goal.tool_in_part.matrix() @ fixed_poses(config)[1]


def fixed_start_problem(config: Config, goal_given: bool, law: str | None, target_id: int) -> str | None:
    """Why the control API's start cannot run on a fixed camera's cell, None when it can: its goal is the
    config's marker goal (the API's is a camera pose), its law needs an eye-to-hand form, its tag is the
    tool's marker, not the part's."""
    if goal_given:
        return (f"a fixed camera's goal is the config's ({', '.join(MARKER_GOALS)}); the API's goal is a "
                "camera pose: start without a goal")
    if law in NO_EYE_TO_HAND:
        return f"law {law!r} {NO_EYE_TO_HAND[law]}: it has no eye-to-hand form"
    if target_id == config.target.part_tag_id:
        return f"target_id {target_id} is the part's marker (target.part_tag_id), not the tool's"
    return None
