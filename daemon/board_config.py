"""The target's markers in the config: `target.family`, and `target.board` (inline, or a board file
named by its path): a list of markers with their poses in the target frame T, or a grid. Checked at load:
the family is one the detector knows, every id is in it, no id twice, no two markers overlap, and
min_markers is at most the board's number of markers. Each problem is one line naming its key."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from vservo.drivers.tag_conventions import MARKER_DICTIONARIES, dictionary_size
from vservo.drivers.yaml_file import read_mapping, resolve_beside
from vservo.servo.errors import ConfigError
from vservo.servo.pose_setting import Pose
from vservo.servo.schema import load, setting
from vservo.servo.target import Board

Vec3 = tuple[float, ...]
DETECTOR_FAMILIES = tuple(MARKER_DICTIONARIES)  # what drivers/apriltag_cv.py ArucoTagDetector detects


def family_refusal(family: object) -> str:
    return (f"unknown tag family {family!r} (the OpenCV detector knows: {', '.join(DETECTOR_FAMILIES)})")


@dataclass(frozen=True)
class MarkerConfig:
    id: int = setting(ge=0, help="the marker's id in the board's family")
    size_m: float = setting(gt=0.0, le=2.0, help="outer edge of the black border")
    X_TM: Pose = setting(default_factory=Pose, help="the marker's pose in the target frame T")


@dataclass(frozen=True)
class GridConfig:
    """rows x cols markers `gap_m` apart centred on T's origin, ids from first_id left to right, top row
    first (OpenCV's GridBoard numbering)."""

    rows: int = setting(ge=1, le=100)
    cols: int = setting(ge=1, le=100)
    marker_size_m: float = setting(gt=0.0, le=2.0)
    gap_m: float = setting(ge=0.0, le=2.0)
    first_id: int = setting(default=0, ge=0)


@dataclass(frozen=True)
class BoardConfig:
    markers: tuple[MarkerConfig, ...] | None = setting(default=None, help="each marker with its pose")
    grid: GridConfig | None = setting(default=None, help="or a regular grid of markers")
    family: str | None = setting(default=None, choices=DETECTOR_FAMILIES, refuse=family_refusal,
                                 help="the board's dictionary; default target.family")
    min_markers: int = setting(default=1, ge=1, help="servo while at least this many markers are usable")

    def board(self) -> Board:
        if self.grid is not None:
            g = self.grid
            return Board.grid(g.rows, g.cols, g.marker_size_m, g.gap_m, g.first_id)
        markers = self.markers or ()
        return Board([m.id for m in markers], [m.size_m for m in markers], [m.X_TM.matrix() for m in markers])

    def problems(self) -> Iterator[tuple[str, str]]:
        """markers or a grid; ids in the board's own family (when it names one) and none twice, checked
        before the geometry; no two markers overlapping; min_markers markers at least."""
        if (self.markers is None) == (self.grid is None):
            yield "", "give either markers or grid"
            return
        if self.markers is not None and not self.markers:
            yield "markers", "a board needs at least one marker"
            return
        ids = list(self.id_problems(self.family)) if self.family else []
        ids += self._duplicates()
        if ids:  # ids first: the geometry of a board with wrong ids is not worth checking
            yield from ids
            return
        geometry = self.board()
        overlap = geometry.overlapping()
        if overlap is not None:
            i, j = overlap
            yield "markers", (f"markers[{i}] (id {geometry.ids[i]}) and markers[{j}] (id {geometry.ids[j]}) "
                              "overlap")
        if self.min_markers > len(geometry):
            yield "min_markers", f"{self.min_markers} is more than the board's {len(geometry)} markers"

    def _where(self, k: int) -> str:
        return f"markers[{k}].id" if self.markers is not None else "grid"

    def _duplicates(self) -> list[tuple[str, str]]:
        first: dict[int, int] = {}
        found = []
        for k, tag_id in enumerate(self.board().ids):
            if tag_id in first:
                found.append((self._where(k), f"duplicate id {tag_id} (also markers[{first[tag_id]}])"))
            first.setdefault(tag_id, k)
        return found

    def id_problems(self, family: str) -> Iterator[tuple[str, str]]:
        """The first id that is not in `family` (the board's own, or the target's when it names none)."""
        n = dictionary_size(self.family or family)
        for k, tag_id in enumerate(self.board().ids):
            if tag_id >= n:
                yield self._where(k), f"id {tag_id} is not in {self.family or family} (ids 0..{n - 1})"
                return


def read_board_file(path: Path, family: str = "36h11") -> tuple[dict, BoardConfig]:
    """A board file's mapping and config, checked on its own (with `family` unless the file names its
    own) so that its errors name the board file."""
    data = read_mapping(path, "board file")
    board = load(BoardConfig, data, str(path))
    if family not in DETECTOR_FAMILIES and not board.family:
        raise ConfigError(f"{path}: family: {family_refusal(family)}")
    errors = [f"{path}: {k}: {m}" for k, m in board.id_problems(family)] if not board.family else []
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
