"""What the control API accepts, validated before anything reaches the daemon: a request that is not
exactly right gets a 4xx with one clear line and never moves the arm."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from vservo.daemon.goal_bounds import GoalBounds, goal_problem
from vservo.servo.errors import InputError
from vservo.servo.se3 import inv, pose_from_rotvec


class RequestError(InputError):
    """A request the API refuses; `status` is the HTTP code (400 malformed, 422 out of range, …)."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message, reason=f"http-{status}")
        self.status = status


@dataclass(frozen=True)
class GoalSpec:
    """The desired camera pose in the target frame, X_TD, in the units and keys of the config's
    goal.camera_in_target (translation in m, θu rotation in degrees)."""

    translation_m: tuple[float, float, float]
    rotation_uthetadeg: tuple[float, float, float]

    def X_TD(self) -> np.ndarray:
        return pose_from_rotvec(self.translation_m, np.deg2rad(self.rotation_uthetadeg))

    def X_DT(self) -> np.ndarray:
        return inv(self.X_TD())


@dataclass(frozen=True)
class StartRequest:
    target_id: int
    goal: GoalSpec | None  # None: the configured goal
    law: str | None  # None: the configured law


_LAW_NAME = re.compile(r"[a-z][a-z0-9_\-]{0,31}")
MAX_BODY_BYTES = 64 * 1024


MAX_INT_DIGITS = 18  # any id or coordinate fits; a 400-digit integer would overflow float()


def parse_json(body: bytes) -> dict[str, Any]:
    """An empty body is {}; anything but a JSON object is a 400 (so is an integer too long for a float;
    ±inf from 1e999 fails the range checks, a 422)."""
    if not body.strip():
        return {}
    try:
        data = json.loads(body, parse_constant=_reject_constant, parse_int=_bounded_int)
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError, RecursionError) as exc:
        raise RequestError(400, f"body is not valid JSON: {str(exc)[:120]}") from None
    if not isinstance(data, dict):
        raise RequestError(400, f"body must be a JSON object, got {type(data).__name__}")
    return data


def _reject_constant(name: str) -> None:
    raise ValueError(f"{name} is not a number")


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise ValueError(f"an integer of {len(text.lstrip('-'))} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def _only(data: dict[str, Any], allowed: set[str]) -> None:
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise RequestError(400, f"unknown field '{unknown[0]}' (expected: {', '.join(sorted(allowed))})")


def _vector3(data: dict[str, Any], key: str) -> tuple[float, float, float]:
    value = data.get(key)
    if (not isinstance(value, list) or len(value) != 3
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
        raise RequestError(400, f"goal.{key} must be a list of 3 numbers")
    return float(value[0]), float(value[1]), float(value[2])


def parse_goal(data: object, bounds: GoalBounds) -> GoalSpec:
    if not isinstance(data, dict):
        raise RequestError(400, "goal must be an object with translation_m and rotation_uthetadeg "
                           "(the camera pose in the target frame, as goal.camera_in_target in the config)")
    _only(data, {"translation_m", "rotation_uthetadeg"})
    goal = GoalSpec(_vector3(data, "translation_m"), _vector3(data, "rotation_uthetadeg"))
    problem = goal_problem(goal.translation_m, goal.rotation_uthetadeg, bounds)
    if problem is not None:
        key, what = problem
        raise RequestError(422, f"goal.{key} {what}" if key else f"goal: {what}")
    return goal


def parse_start(data: dict[str, Any], bounds: GoalBounds) -> StartRequest:
    _only(data, {"target_id", "goal", "law"})
    target_id = data.get("target_id")
    if not isinstance(target_id, int) or isinstance(target_id, bool):
        raise RequestError(400, "target_id must be an integer tag id")
    if not 0 <= target_id <= bounds.max_tag_id:
        raise RequestError(422, f"target_id {target_id} is out of range 0..{bounds.max_tag_id}")
    law = data.get("law")
    if law is not None and (not isinstance(law, str) or not _LAW_NAME.fullmatch(law)):
        raise RequestError(400, "law must be a law name such as \"ibvs\" (lower case, at most 32 chars)")
    goal = parse_goal(data["goal"], bounds) if data.get("goal") is not None else None
    return StartRequest(target_id, goal, law)


def parse_stop_reason(data: dict[str, Any]) -> str:
    _only(data, {"reason"})
    reason = data.get("reason", "operator stop")
    if not isinstance(reason, str) or not 0 < len(reason) <= 200 or not reason.isprintable():
        raise RequestError(400, "reason must be a printable string of 1..200 characters")
    return reason
