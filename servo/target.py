"""Target geometry: the fiducial tag (or board of tags, `Board`) the camera servos on, in its frame T.

The tag frame T has its origin at the tag centre, x right, y up, z out of the tag towards the viewer
(OpenCV's ArUco convention). Its corners, in our corner order (top-left, top-right, bottom-right,
bottom-left of the marker as drawn by `cv2.aruco.generateImageMarker`), are at (−s/2, s/2, 0),
(s/2, s/2, 0), (s/2, −s/2, 0), (−s/2, −s/2, 0): the order `cv2.SOLVEPNP_IPPE_SQUARE` requires.
How each detector's corner order and pixel offset map onto this order is drivers/tag_conventions.py.
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def tag_corners_T(tag_size_m: float) -> Array:
    """(4, 3) corners of a tag of side `tag_size_m` (outer edge of the black border) in its frame T,
    in our corner order."""
    h = float(tag_size_m) / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


class Board:
    """A rigid target of several square markers with known poses X_TM in the target frame T (a marker's
    frame M is the tag frame above, its corners `tag_corners_T(size)` in M). `ids`, `sizes_m` and `X_TM`
    are in board order; the board's feature points are the markers' corners, 4 per marker, in that
    order."""

    def __init__(self, ids: list[int], sizes_m: list[float], X_TM: list[Array]) -> None:
        self.ids = [int(i) for i in ids]
        self.sizes_m = [float(s) for s in sizes_m]
        self.X_TM = [np.asarray(X, dtype=float) for X in X_TM]
        self._index = {tag_id: k for k, tag_id in enumerate(self.ids)}

    @classmethod
    def grid(cls, rows: int, cols: int, marker_size_m: float, gap_m: float, first_id: int = 0) -> Board:
        """Markers in `rows` x `cols`, `gap_m` apart, centred on T's origin, all facing +z; ids from
        `first_id` left to right, top (+y) row first, as OpenCV's GridBoard numbers them."""
        pitch = marker_size_m + gap_m
        ids, X_TM = [], []
        for r in range(rows):
            for c in range(cols):
                X = np.eye(4)
                X[:2, 3] = ((c - (cols - 1) / 2) * pitch, ((rows - 1) / 2 - r) * pitch)
                ids.append(first_id + r * cols + c)
                X_TM.append(X)
        return cls(ids, [marker_size_m] * len(ids), X_TM)

    def __len__(self) -> int:
        return len(self.ids)

    def to_dict(self) -> dict:
        """Plain data (ids, sizes, 4x4 X_TM) for files (calibration datasets)."""
        return {"ids": self.ids, "sizes_m": self.sizes_m, "X_TM": [X.tolist() for X in self.X_TM]}

    @classmethod
    def from_dict(cls, d: dict) -> Board:
        return cls(list(d["ids"]), list(d["sizes_m"]), [np.asarray(X, dtype=float).reshape(4, 4)
                                                        for X in d["X_TM"]])

    def index(self, tag_id: int) -> int | None:
        """Board position of marker `tag_id`, None when it is not on the board."""
        return self._index.get(int(tag_id))

    def marker_corners_T(self, k: int) -> Array:
        """(4, 3) corners of the board's k-th marker in T, in our corner order."""
        X = self.X_TM[k]
        return tag_corners_T(self.sizes_m[k]) @ X[:3, :3].T + X[:3, 3]

    def corners_T(self, ks: list[int] | None = None) -> Array:
        """(4k, 3) corners in T of the markers at board positions `ks` (default: all), 4 per marker."""
        which = list(range(len(self))) if ks is None else ks
        return np.concatenate([self.marker_corners_T(k) for k in which]) if which else np.zeros((0, 3))

    def extent_m(self) -> float:
        """Largest distance between two corners of the board (its size, for tolerances)."""
        p = self.corners_T()
        return float(np.max(np.linalg.norm(p[:, None] - p[None], axis=2)))

    def overlapping(self, tol_m: float = 1e-9) -> tuple[int, int] | None:
        """Board positions (i, j), i < j, of the first two (in board order) coplanar markers whose squares
        overlap (more than touch), None when none do. Markers in different planes are not compared; only
        markers whose bounding boxes meet are (`_nearby_pairs`), so a board of n markers that do not
        overlap is checked in O(n log n), not O(n²)."""
        if len(self) < 2:
            return None
        corners = np.asarray([self.marker_corners_T(k) for k in range(len(self))])
        pairs = _nearby_pairs(corners, tol_m)
        normals = np.asarray([X[:3, 2] for X in self.X_TM])
        hits = np.flatnonzero(_coplanar_overlap(corners, normals, pairs, tol_m))
        return (int(pairs[hits[0], 0]), int(pairs[hits[0], 1])) if len(hits) else None

    def clearance_m(self, k: int) -> float:
        """Distance in its plane from marker k's square to the nearest coplanar marker's square (inf when
        none): how wide a white margin around it may be drawn without covering another marker."""
        best = np.inf
        for j in range(len(self)):
            if j != k and _coplanar(self.X_TM[k], self.X_TM[j], 1e-9):
                a = _in_plane(self.marker_corners_T(k), self.X_TM[k])
                b = _in_plane(self.marker_corners_T(j), self.X_TM[k])
                best = min(best, _polygon_distance(a, b))
        return float(best)


_CELL_OFFSETS = np.array(list(itertools.product((0, 1), repeat=3)))  # the 2 x 2 x 2 cells a box may touch


def _nearby_pairs(corners: Array, tol_m: float) -> NDArray[np.int_]:
    """(m, 2) board positions (i, j), i < j, in lexicographic order, of the (n, 4, 3) markers' corners
    whose axis-aligned bounding boxes (grown by `tol_m`) meet. A grid of cells per size class: a marker
    whose box is at most 2^(L-1) wide lies in at most 2 x 2 x 2 cells of side 2^L of class L, and meets
    the markers of its class and of the larger ones in the cells its box touches there. Markers that do
    not overlap share a cell with a bounded number of others: the work is O(n log n) (the sorts)."""
    lo, hi = corners.min(axis=1) - tol_m, corners.max(axis=1) + tol_m
    lo, hi = lo - lo.min(axis=0), hi - lo.min(axis=0)  # cells counted from the board's corner
    size_class = np.ceil(np.log2(np.max(hi - lo, axis=1))).astype(int) + 1
    found = [np.zeros((0, 2), dtype=int)]
    for level in np.unique(size_class):
        first, last = np.floor(lo / 2.0**level).astype(np.int64), np.floor(hi / 2.0**level).astype(np.int64)
        cells = first[:, None, :] + _CELL_OFFSETS  # (n, 8, 3)
        touched = np.all(cells <= last[:, None, :], axis=2)
        owner = np.broadcast_to(np.arange(len(lo))[:, None], touched.shape)
        members = touched & (size_class == level)[:, None]
        queries = touched & (size_class <= level)[:, None]  # its own class and the smaller ones
        _, key = np.unique(np.concatenate([cells[members], cells[queries]]), axis=0, return_inverse=True)
        key = key.ravel()
        member_key, query_key = key[: members.sum()], key[members.sum():]
        order = np.argsort(member_key, kind="stable")
        member_key, member = member_key[order], owner[members][order]
        start = np.searchsorted(member_key, query_key, "left")
        count = np.searchsorted(member_key, query_key, "right") - start
        k = np.repeat(owner[queries], count)
        j = member[np.arange(count.sum()) - np.repeat(np.cumsum(count) - count - start, count)]
        meet = (k != j) & np.all(lo[k] <= hi[j], axis=1) & np.all(lo[j] <= hi[k], axis=1)
        found.append(np.sort(np.stack([k[meet], j[meet]], axis=1), axis=1))
    return np.unique(np.concatenate(found), axis=0)


def _coplanar_overlap(corners: Array, normals: Array, pairs: NDArray[np.int_], tol_m: float
                      ) -> NDArray[np.bool_]:
    """For each pair (i, j) of `pairs`: both markers lie in one plane (normals parallel, j's corners on
    i's plane) and their squares overlap by more than `tol_m`: no edge normal of either, in i's plane,
    separates them (the separating-axis test of two convex quadrilaterals; touching edges do not count)."""
    a, b, n = corners[pairs[:, 0]], corners[pairs[:, 1]], normals[pairs[:, 0]]
    coplanar = (np.abs(np.abs(np.sum(n * normals[pairs[:, 1]], axis=1)) - 1.0) < 1e-9) & (
        np.abs(np.sum(n * (b[:, 0] - a[:, 0]), axis=1)) <= max(tol_m, 1e-9))
    edges = np.concatenate([np.roll(a, -1, axis=1) - a, np.roll(b, -1, axis=1) - b], axis=1)  # (m, 8, 3)
    axes = np.cross(n[:, None, :], edges)  # in i's plane, perpendicular to each edge, as long as it
    pa, pb = np.einsum("mkd,mcd->mkc", axes, a), np.einsum("mkd,mcd->mkc", axes, b)
    margin = tol_m * np.linalg.norm(axes, axis=2)
    separated = (pa.max(axis=2) <= pb.min(axis=2) + margin) | (pb.max(axis=2) <= pa.min(axis=2) + margin)
    return coplanar & ~separated.any(axis=1)


def _coplanar(X_a: Array, X_b: Array, tol_m: float) -> bool:
    """Both markers lie in one plane (normals parallel, b's origin on a's plane)."""
    n_a, n_b = X_a[:3, 2], X_b[:3, 2]
    return bool(abs(abs(n_a @ n_b) - 1.0) < 1e-9 and abs(n_a @ (X_b[:3, 3] - X_a[:3, 3])) <= max(tol_m, 1e-9))


def _in_plane(p_T: Array, X_TM: Array) -> Array:
    """2D coordinates of points of M's plane in M's x, y axes."""
    return (p_T - X_TM[:3, 3]) @ X_TM[:3, :2]


def _polygon_distance(a: Array, b: Array) -> float:
    """Distance between two disjoint convex polygons: the least vertex-to-edge distance either way."""
    best = np.inf
    for p, q in ((a, b), (b, a)):
        for k in range(len(q)):
            s, e = q[k], q[(k + 1) % len(q)]
            d = e - s
            t = np.clip((p - s) @ d / (d @ d), 0.0, 1.0)
            best = min(best, float(np.min(np.linalg.norm(p - (s + t[:, None] * d), axis=1))))
    return best
