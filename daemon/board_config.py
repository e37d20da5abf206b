"""The target's markers in the config: `target.family`, and `target.board` (inline, or a board file
named by its path): a list of markers with their poses in the target frame T, or a grid. Checked at load:
the family is one the detector knows, every id is in it, no id twice, no two markers overlap, and
min_markers is at most the board's number of markers. Each problem is one line naming its key."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vservo.daemon.schema import load_into, read_yaml, resolve_beside, spec
from vservo.drivers.tag_conventions import MARKER_DICTIONARIES, dictionary_size
from vservo.servo.errors import ConfigError
from vservo.servo.se3 import pose_from_rotvec
from vservo.servo.target import Board

Vec3 = tuple[float, ...]
DETECTOR_FAMILIES = tuple(MARKER_DICTIONARIES)  # what drivers/apriltag_cv.py ArucoTagDetector detects


@dataclass(frozen=True)
class MarkerPoseConfig:
    """X_TM: translation (m) and θu rotation (degrees) of a marker in the target frame T."""

    translation_m: Vec3 = spec(length=3, default=(0.0, 0.0, 0.0))
    rotation_uthetadeg: Vec3 = spec(length=3, default=(0.0, 0.0, 0.0))


@dataclass(frozen=True)
class MarkerConfig:
    id: int = spec(ge=0)
    size_m: float = spec(gt=0.0, le=2.0, help="outer edge of the black border")
    X_TM: MarkerPoseConfig = field(default_factory=MarkerPoseConfig)


@dataclass(frozen=True)
class GridConfig:
    """rows x cols markers `gap_m` apart centred on T's origin, ids from first_id left to right, top row
    first (OpenCV's GridBoard numbering)."""

    rows: int = spec(ge=1, le=100)
    cols: int = spec(ge=1, le=100)
    marker_size_m: float = spec(gt=0.0, le=2.0)
    gap_m: float = spec(ge=0.0, le=2.0)
    first_id: int = spec(default=0, ge=0)


@dataclass(frozen=True)
class BoardConfig:
    markers: tuple[MarkerConfig, ...] | None = None
    grid: GridConfig | None = None
    family: str | None = spec(default=None, help="the board's dictionary; default target.family")
    min_markers: int = spec(default=1, ge=1, help="servo while at least this many markers are usable")

    def board(self) -> Board:
        if self.grid is not None:
            g = self.grid
            return Board.grid(g.rows, g.cols, g.marker_size_m, g.gap_m, g.first_id)
        markers = self.markers or ()
        return Board([m.id for m in markers], [m.size_m for m in markers],
                     [pose_from_rotvec(m.X_TM.translation_m, np.deg2rad(m.X_TM.rotation_uthetadeg))
                      for m in markers])


def family_errors(family: str, key: str, source: str) -> list[str]:
    if family in DETECTOR_FAMILIES:
        return []
    return [f"{source}: {key}: unknown tag family {family!r} (the OpenCV detector knows: "
            f"{', '.join(DETECTOR_FAMILIES)})"]


def board_errors(board: BoardConfig, family: str, source: str, prefix: str) -> list[str]:
    """Every problem of a (schema-valid) board, one line each naming its key under `prefix`."""
    key = f"{prefix}." if prefix else ""
    if board.family is not None:
        family = board.family
        if errors := family_errors(family, f"{key}family", source):
            return errors
    if (board.markers is None) == (board.grid is None):
        return [f"{source}: {prefix or '(top level)'}: give either markers or grid"]
    if board.markers is not None and not board.markers:
        return [f"{source}: {key}markers: a board needs at least one marker"]
    geometry = board.board()
    errors = []
    first: dict[int, int] = {}
    where = (lambda k: f"{key}markers[{k}].id") if board.markers is not None else (lambda k: f"{key}grid")
    for k, tag_id in enumerate(geometry.ids):
        if tag_id >= dictionary_size(family):
            errors.append(f"{source}: {where(k)}: id {tag_id} is not in {family} "
                          f"(ids 0..{dictionary_size(family) - 1})")
            break
        if tag_id in first:
            errors.append(f"{source}: {where(k)}: duplicate id {tag_id} (also markers[{first[tag_id]}])")
        first.setdefault(tag_id, k)
    if errors:  # ids first: the geometry of a board with wrong ids is not worth checking
        return errors
    overlap = geometry.overlapping()
    if overlap is not None:
        i, j = overlap
        which = f"markers[{i}] (id {geometry.ids[i]}) and markers[{j}] (id {geometry.ids[j]})"
        errors.append(f"{source}: {key}markers: {which} overlap")
    if board.min_markers > len(geometry):
        errors.append(f"{source}: {key}min_markers: {board.min_markers} is more than the board's "
                      f"{len(geometry)} markers")
    return errors


def read_board_file(path: Path, family: str = "36h11") -> tuple[dict, BoardConfig]:
    """A board file's mapping and config, checked on its own (with `family` unless the file names its
    own) so that its errors name the board file."""
    data = read_yaml(path, "board file")
    board = load_into(BoardConfig, data, str(path))
    family = board.family or family
    errors = family_errors(family, "family", str(path)) or board_errors(board, family, str(path), "")
    if errors:
        raise ConfigError("\n".join(errors))
    return data, board


def load_board(path: str | Path, family: str = "36h11") -> tuple[Board, str, BoardConfig]:
    """A board file on its own (`vservo target render`, calibration): the board, its family, its config."""
    _, board = read_board_file(Path(path), family)
    return board.board(), board.family or family, board


def with_board_file(data: dict, config_path: Path) -> dict:
    """`target.board` given as a path (relative to the config file) replaced by the board file's
    contents."""
    target = data.get("target")
    if not isinstance(target, dict) or not isinstance(target.get("board"), str):
        return data
    path = resolve_beside(target["board"], config_path)
    family = target.get("family", "36h11")
    try:
        board, _ = read_board_file(path, family if isinstance(family, str) else "36h11")
    except ConfigError as exc:  # each line names the config's key, then the board file's own
        raise ConfigError("\n".join(f"{config_path}: target.board: {line}"
                                     for line in exc.message.splitlines())) from None
    return {**data, "target": {**target, "board": board}}
