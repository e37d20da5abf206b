"""The project's message types to JSON-able dicts and back, exactly: floats go through `repr`, so a
float64 read back is the float64 written (what bit-identical replay needs). The JSON is strict (the
Foxglove app rejects NaN literals): NaN is written as null and ±inf as "inf"/"-inf", and both come back
as floats where a number is expected."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from vservo.drivers.interfaces import Detection, Detections, Frame, RobotState
from vservo.servo.camera import PinholeCamera
from vservo.servo.laws.base import Goal, LawOutput


def _number(x: float) -> float | str | None:
    if math.isfinite(x):
        return x
    return None if math.isnan(x) else ("inf" if x > 0 else "-inf")


def _float(value: Any) -> float:
    """A number written by `_number`."""
    return math.nan if value is None else float(value)


def to_jsonable(value: Any) -> Any:
    """numpy arrays and scalars, dataclasses, tuples and paths to plain (strict) JSON values."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "biu" or (value.dtype.kind == "f" and np.isfinite(value).all()):
            return value.tolist()  # already plain JSON values: Python floats are the float64s, exactly
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        return to_jsonable(value.item())
    if isinstance(value, float):
        return _number(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, str | int | bool) or value is None:
        return value
    return str(value)


MAX_ITEMS = 1_000_000  # values in one message: a 640x480 depth image is 0.3 M


def expanded_items(value: Any, limit: int = MAX_ITEMS) -> int:
    """How many values `value` becomes in JSON, each shared list or dict counted once per reference (as
    to_jsonable writes it), without expanding it; stops counting past `limit`. A config holding a YAML
    alias bomb is a few KB in memory and 10^10 values in JSON."""
    size: dict[int, int] = {}

    def count(v: Any, depth: int) -> int:
        if isinstance(v, np.ndarray):  # nested lists, as tolist() writes it
            n = 1
            for d in reversed(v.shape):
                n = 1 + d * n
            return n
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            v = {f.name: getattr(v, f.name) for f in dataclasses.fields(v)}
        if not isinstance(v, dict | list | tuple):
            return 1
        if id(v) in size:
            return size[id(v)]
        if depth > 100:
            return limit + 1  # deeper than any message: refuse
        n = 1
        for item in v.values() if isinstance(v, dict) else v:
            n += count(item, depth + 1)
            if n > limit:
                break
        size[id(v)] = n
        return n

    return count(value, 0)


def bounded_jsonable(value: Any, max_items: int = MAX_ITEMS) -> Any:
    """to_jsonable, refusing (ValueError) a value that would expand to more than `max_items` values."""
    if expanded_items(value, max_items) > max_items:
        raise ValueError(f"a message of more than {max_items} values")
    return to_jsonable(value)


def dumps(message: Any, max_items: int = MAX_ITEMS) -> bytes:
    """Strict JSON; ValueError when the message would expand to more than `max_items` values."""
    return json.dumps(bounded_jsonable(message, max_items), separators=(",", ":"), allow_nan=False).encode()


@dataclass(frozen=True)
class EncodedPlan:
    """A `planned` law's plan for /vservo/plan, encoded by `dumps` ahead (in the plan worker's process,
    daemon/plan_worker.py), with its planned pixels (K, N, 2), which the recorder draws over the image."""

    data: bytes
    points_px: np.ndarray


def loads(data: bytes) -> Any:
    return json.loads(data)


def _array(value: Any) -> np.ndarray | None:
    return None if value is None else np.asarray(value, dtype=float)


def frame_meta(frame: Frame, encoding: str) -> dict:
    """Everything about a frame but its pixels."""
    return {
        "seq": int(frame.seq), "t_capture": float(frame.t_capture), "camera": frame.camera.to_dict(),
        "shape": list(frame.image.shape), "encoding": encoding, "has_depth": frame.depth_m is not None,
        **({} if frame.right is None or frame.X_RL is None else {"right": {
            "camera": frame.right.camera.to_dict(), "X_RL": np.asarray(frame.X_RL, dtype=float).tolist()}}),
    }


def frame_from_meta(meta: dict, image: np.ndarray, depth_m: np.ndarray | None,
                    right_image: np.ndarray | None = None) -> Frame:
    frame = Frame(image=image, t_capture=_float(meta["t_capture"]), seq=int(meta["seq"]),
                  camera=PinholeCamera.from_dict(meta["camera"]), depth_m=depth_m)
    if right_image is not None and "right" in meta:  # a stereo frame: its right view
        frame.right = Frame(image=right_image, t_capture=frame.t_capture, seq=frame.seq,
                            camera=PinholeCamera.from_dict(meta["right"]["camera"]))
        frame.X_RL = np.asarray(meta["right"]["X_RL"], dtype=float).reshape(4, 4)
    return frame


def detections_from_json(d: dict) -> Detections:
    tags = [
        Detection(tag_id=int(t["tag_id"]), corners=np.asarray(t["corners"], dtype=float),
                  poses_CT=[np.asarray(X, dtype=float) for X in t.get("poses_CT", [])],
                  reprojection_errors_px=[_float(e) for e in t.get("reprojection_errors_px", [])])
        for t in d["tags"]
    ]
    return Detections(frame_seq=int(d["frame_seq"]), t_capture=_float(d["t_capture"]), tags=tags)


def goal_from_json(d: dict) -> Goal:
    return Goal(points_px=np.asarray(d["points_px"], dtype=float), depths_m=_array(d.get("depths_m")),
                X_DT=_array(d.get("X_DT")))


def law_from_json(d: dict) -> LawOutput:
    return LawOutput(V_C=np.asarray(d["V_C"], dtype=float), error_px=_float(d["error_px"]),
                     diagnostics={str(k): _float(v) for k, v in d.get("diagnostics", {}).items()})


_ROBOT_ARRAYS = ("q", "qd", "X_BE", "V_B")


def robot_state_from_json(d: dict) -> RobotState:
    types = {f.name: f.type for f in dataclasses.fields(RobotState)}
    kwargs = {k: v for k, v in d.items() if k in types}
    for k, v in kwargs.items():
        if k in _ROBOT_ARRAYS:
            kwargs[k] = np.asarray(v, dtype=float)
        elif types[k] in ("float", float):
            kwargs[k] = _float(v)
    return RobotState(**kwargs)


def twist_to_json(V: np.ndarray | None) -> dict:
    """A twist (v, ω); None stands for "stop" (speedStop instead of speedL)."""
    if V is None:
        return {"V": None}
    V = np.asarray(V, dtype=float)
    return to_jsonable({"V": V, "v": V[:3], "w": V[3:]})


def twist_from_json(d: dict) -> np.ndarray | None:
    return _array(d["V"])
