"""A capture session on disk, appendable and resumable:

    DIR/dataset.json   plan and context: nominal camera, tag size (or the board), X_BT (when known),
                       planned X_BE
    DIR/views.jsonl    one line per captured pose: index, X_BE (UR 6-vector), q, detections
    DIR/images/        pose_NNN_frame_K.png (optional)

and its conversion to a lattice (intrinsics) or to hand-eye data."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from vservo.calib import fields
from vservo.calib.fields import FieldError
from vservo.calib.handeye import HandEyeData
from vservo.calib.lattice import Lattice
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError
from vservo.servo.se3 import inv, matrix_to_ur_pose, transform_points
from vservo.servo.target import Board, tag_corners_T

Array = NDArray[np.float64]


@dataclass
class View:
    index: int
    X_BE: Array
    q: Array
    tags: dict[int, Array]  # tag id -> (4, 2) corners, mean over frames
    frames: int = 1
    corner_std_px: float = 0.0

    def to_json(self) -> str:
        return json.dumps({
            "index": self.index, "X_BE": matrix_to_ur_pose(self.X_BE).tolist(), "q": list(map(float, self.q)),
            "tags": {str(k): v.tolist() for k, v in self.tags.items()}, "frames": self.frames,
            "corner_std_px": self.corner_std_px,
        })

    @staticmethod
    def from_json(d: object, camera: PinholeCamera) -> View:
        """A line of views.jsonl, every value checked (FieldError naming the key)."""
        if not isinstance(d, dict):
            raise FieldError("a view is a JSON object")
        key = "index"
        try:
            index = fields.integer(d["index"], 0, 1_000_000)
            key = "X_BE"
            X_BE = fields.pose6(d["X_BE"])
            key = "q"
            q = fields.numbers(d["q"], (6,))
            key = "tags"
            if not isinstance(d["tags"], dict):
                raise FieldError("expected a mapping of tag id to 4 corners")
            tags = {}
            for k, v in d["tags"].items():
                key = f"tags.{k}"[:40]
                if not k.isdigit() or len(k) > 10:
                    raise FieldError("a tag id is a whole number")
                tags[int(k)] = fields.corners(v, camera.width, camera.height)
            key = "frames"
            frames = fields.integer(d.get("frames", 1), 1, 1000)
            key = "corner_std_px"
            spread = fields.number(d.get("corner_std_px", 0.0), 0.0, 1e6)
        except KeyError:
            raise FieldError(f"{key}: missing") from None
        except FieldError as exc:
            raise FieldError(f"{key}: {exc}") from None
        return View(index, X_BE, q, tags, frames, spread)


@dataclass
class Dataset:
    root: Path
    camera: PinholeCamera
    tag_size_m: float
    planned_X_BE: list[Array]
    X_BT: Array | None = None
    meta: dict = field(default_factory=dict)
    views: list[View] = field(default_factory=list)
    board: Board | None = None  # the target is a board: each id's corners are its marker's in T

    def corners_T(self, tag_id: int) -> Array | None:
        """Corners in T of marker `tag_id`: the board's (None when not on it), or the one tag's."""
        if self.board is None:
            return tag_corners_T(self.tag_size_m)
        k = self.board.index(tag_id)
        return None if k is None else self.board.marker_corners_T(k)

    @property
    def done(self) -> set[int]:
        return {v.index for v in self.views}

    def header(self) -> dict:
        return {
            "version": 1, "camera": self.camera.to_dict(), "tag_size_m": self.tag_size_m,
            "X_BT": None if self.X_BT is None else matrix_to_ur_pose(self.X_BT).tolist(),
            "planned_X_BE": [matrix_to_ur_pose(X).tolist() for X in self.planned_X_BE], "meta": self.meta,
            **({} if self.board is None else {"board": self.board.to_dict()}),
        }

    def same_plan(self, other: Dataset) -> bool:
        a, b = np.array(self.planned_X_BE), np.array(other.planned_X_BE)
        same_poses = a.shape == b.shape and bool(np.allclose(a, b, atol=1e-9))
        return same_poses and self.tag_size_m == other.tag_size_m

    def append(self, view: View) -> None:
        path = self.root / "views.jsonl"
        try:
            with path.open("a") as f:
                f.write(view.to_json() + "\n")
                f.flush()
        except OSError as exc:
            raise InputError(f"cannot append to {path}: {exc.strerror}; the views before are kept, rerun to "
                             "resume") from None
        self.views.append(view)

    def to_lattice(self, X_BT: Array | None = None) -> Lattice:
        """Tag corners in the flange frame E, p_E = X_EB · X_BT · p_T, with their pixels: the arm as the
        CMM (docs/facts/calibration-notes.md). The camera pose estimated with it is X_CE."""
        X_BT = self.X_BT if X_BT is None else X_BT
        if X_BT is None:
            raise InputError(f"{self.root}: the lattice needs the target pose in the base (X_BT); "
                             "give --target-in-base")
        pts, uvs = [], []
        for v in self.views:
            for tag_id, corners in v.tags.items():
                p_T = self.corners_T(tag_id)
                if p_T is not None:  # every marker of a board: 4 points each
                    pts.append(transform_points(inv(v.X_BE) @ X_BT, p_T))
                    uvs.append(corners)
        if not pts:
            raise InputError(f"{self.root}: no detections in the dataset")
        return Lattice(np.vstack(pts), np.vstack(uvs), self.camera.width, self.camera.height)

    def to_handeye(self, camera: PinholeCamera, tag_id: int | None = None) -> HandEyeData:
        """The views as hand-eye data with known intrinsics: of a board, every marker at once (one rigid
        target, 4 points each, NaN where a view missed a marker); of one tag, or of the one marker
        `tag_id` names, its 4 corners (without a board and a tag_id: the lowest id seen)."""
        ids = sorted({k for v in self.views for k in v.tags if self.corners_T(k) is not None})
        if not ids:
            raise InputError(f"{self.root}: no detections in the dataset")
        if tag_id is not None and tag_id not in ids:
            raise InputError(f"{self.root}: tag {tag_id} is not in the dataset (seen: {ids})")
        tags = [tag_id] if tag_id is not None else ids if self.board is not None else ids[:1]
        views = [v for v in self.views if any(k in v.tags for k in tags)]
        unseen = np.full((4, 2), np.nan)
        uv = np.array([np.vstack([v.tags.get(k, unseen) for k in tags]) for v in views])
        points_T = np.vstack([self.corners_T(k) for k in tags])
        return HandEyeData(np.array([v.X_BE for v in views]), uv, points_T, camera)


def create(root: str | Path, camera: PinholeCamera, tag_size_m: float, planned_X_BE: list[Array],
           X_BT: Array | None, meta: dict | None = None, resume: bool = True,
           board: Board | None = None) -> Dataset:
    """A new dataset, or the existing one in `root` when it holds the same plan (resume)."""
    root = Path(root)
    new = Dataset(root, camera, tag_size_m, list(planned_X_BE), X_BT, meta or {}, board=board)
    if (root / "dataset.json").exists():
        old = load(root)
        if not resume:
            raise InputError(f"{root} already holds a dataset; choose another --out or resume it")
        if not old.same_plan(new):
            raise InputError(f"{root} holds a dataset captured with another pose grid; use a new --out")
        drop_cut_line(root, old.camera)
        return old
    try:
        root.mkdir(parents=True, exist_ok=True)
        (root / "dataset.json").write_text(json.dumps(new.header(), indent=1))
    except OSError as exc:
        raise InputError(f"cannot create the dataset {root}: {exc.strerror}") from None
    return new


def _header(h: object, root: Path) -> Dataset:
    """dataset.json's values, each checked (FieldError naming the key)."""
    if not isinstance(h, dict):
        raise FieldError("not a JSON object")
    key = "camera"
    try:
        cam = fields.camera(h["camera"])
        key = "tag_size_m"
        tag_size = fields.number(h["tag_size_m"], 0.0, fields.MAX_TAG_SIZE_M, low_open=True)
        key = "planned_X_BE"
        if not isinstance(h["planned_X_BE"], list):
            raise FieldError("expected a list of poses")
        planned = [fields.pose6(p) for p in h["planned_X_BE"]]
        key = "X_BT"
        X_BT = None if h.get("X_BT") is None else fields.pose6(h["X_BT"])
        key = "board"
        board = None if h.get("board") is None else fields.board(h["board"])
        key = "meta"
        meta = h.get("meta", {})
        if not isinstance(meta, dict):
            raise FieldError("expected a mapping")
    except KeyError:
        raise FieldError(f"{key}: missing") from None
    except FieldError as exc:
        raise FieldError(f"{key}: {exc}") from None
    return Dataset(root, cam, tag_size, planned, X_BT, meta, board=board)


def _views(path: Path, camera: PinholeCamera) -> tuple[list[View], int | None]:
    """The views of views.jsonl and, when its last line was cut by an interruption (no newline, not a
    whole view), the offset where that line starts (None otherwise)."""
    if not path.exists():
        return [], None
    data = path.read_bytes()
    lines = data.split(b"\n")
    views, seen, offset = [], set(), 0
    for n, raw in enumerate(lines, start=1):
        last = n == len(lines)
        if raw.strip():
            try:
                view = View.from_json(json.loads(raw), camera)
            except (ValueError, RecursionError) as exc:  # JSONDecodeError and FieldError are ValueErrors
                if last:  # a line cut by an interruption: that pose is captured again
                    return views, offset
                what = "not JSON" if isinstance(exc, json.JSONDecodeError) else str(exc)
                raise InputError(f"{path}: line {n}: {what}") from None
            if view.index in seen:
                raise InputError(f"{path}: line {n}: view {view.index} appears twice")
            seen.add(view.index)
            views.append(view)
        offset += len(raw) + 1
    return views, None


def load(root: str | Path) -> Dataset:
    root = Path(root)
    try:
        h = json.loads((root / "dataset.json").read_text())
    except OSError:
        raise InputError(f"{root}: not a calibration dataset (no readable dataset.json)") from None
    except (ValueError, RecursionError):
        raise InputError(f"{root}/dataset.json: not JSON") from None
    try:
        ds = _header(h, root)
    except FieldError as exc:
        raise InputError(f"{root}/dataset.json: {exc}") from None
    try:
        ds.views, _ = _views(root / "views.jsonl", ds.camera)
    except OSError as exc:
        raise InputError(f"{root}/views.jsonl: cannot read it ({exc.strerror})") from None
    return ds


def drop_cut_line(root: str | Path, camera: PinholeCamera) -> None:
    """Removes a last line that an interruption cut, so that appended views start on a line of their
    own."""
    path = Path(root) / "views.jsonl"
    try:
        _, cut = _views(path, camera)
        if cut is not None:
            with path.open("r+b") as f:
                f.truncate(cut)
        elif path.exists() and path.stat().st_size and not path.read_bytes().endswith(b"\n"):
            with path.open("ab") as f:
                f.write(b"\n")
    except OSError as exc:
        raise InputError(f"{path}: cannot repair its last line ({exc.strerror})") from None
