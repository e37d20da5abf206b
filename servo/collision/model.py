"""The collision model of an arm in its cell: the arm's link capsules (servo/collision/arm.py), the tool
and the camera's body on the flange, the cell's obstacles, and the pairs of them the safety filter keeps
apart, with their distances and how fast each distance changes with the joint rates.

Frames: every shape on link i is rigid in DH frame i of the arm's own kinematics (URModel.joint_frames),
obstacles are in the base frame B; the tool and camera body are on the flange E (frame 6). So the model
is right for every supported arm, and the TCP offset does not change it.

Pairs: each arm shape against each obstacle, and each two arm shapes at least two links apart; less the
pairs whose distance changes by less than the clearance over SAMPLES random joint configurations (the
base against an obstacle, the shoulder's housing above the base: the arm's construction fixes them) or
that are within the clearance in every one of them (two wrist housings that always touch: MoveIt Setup
Assistant's "always in collision" rule).

Rates: a pair's distance d between its closest points c_A, c_B (unit n from A to B) changes as
ḋ = n·(ċ_B − ċ_A), and a point c on link i moves as ċ = Σ_{j≤i} q̇_j z_{j−1} × (c − o_{j−1}) (z, o the
joint axes and origins, as in URModel.jacobian), so ḋ = g·q̇ with g_j = z_{j−1}·((c_B − o_{j−1}) × n) on
B's joints less the same on A's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from vservo.servo.collision import distance as dist
from vservo.servo.collision.arm import CAPSULES, LINK_NAMES
from vservo.servo.collision.shapes import BoxShape, CapsuleShape, CellShapes, PlaneShape
from vservo.servo.kinematics.ur import URModel

Array = NDArray[np.float64]
SAMPLES = 512  # configurations that decide which arm pairs cannot change or always touch
FLANGE = 6  # the link (DH frame) the tool and the camera's body are on


@dataclass(frozen=True)
class Shape:
    """One shape: `kind` capsule (a, b, radius), box (center, R, half sizes) or plane (point, normal),
    in the frame of `link` (−1: the base frame, a fixed obstacle)."""

    name: str
    link: int
    kind: str
    a: Array = field(default_factory=lambda: np.zeros(3))  # capsule end / box centre / plane point
    b: Array = field(default_factory=lambda: np.zeros(3))  # capsule end / box half sizes / plane normal
    R: Array = field(default_factory=lambda: np.eye(3))  # box axes
    radius: float = 0.0
    key: str = ""  # unique among the model's shapes (a link of several capsules: `upper_arm:1`)

    @property
    def id(self) -> str:
        return self.key or self.name

    @property
    def fixed(self) -> bool:
        return self.link <= 0

    def describe(self) -> str:
        """`capsule r 95 mm from [..] to [..] m` (in its own frame)."""
        f = lambda v: "[" + ", ".join(f"{x:.3f}" for x in v) + "]"  # noqa: E731
        if self.kind == "capsule":
            return f"capsule r {self.radius * 1e3:.0f} mm, {f(self.a)} to {f(self.b)} m"
        if self.kind == "box":
            return f"box {f(2 * self.b)} m at {f(self.a)} m"
        return f"plane through {f(self.a)} m, normal {f(self.b)}"


def shape_of(name: str, link: int, s: PlaneShape | BoxShape | CapsuleShape) -> Shape:
    if isinstance(s, CapsuleShape):
        return Shape(name, link, "capsule", np.asarray(s.a_m, float), np.asarray(s.b_m, float),
                     radius=float(s.radius_m))
    if isinstance(s, BoxShape):
        return Shape(name, link, "box", np.asarray(s.center_m, float), 0.5 * np.asarray(s.size_m, float),
                     s.rotation())
    return Shape(name, link, "plane", np.asarray(s.point_m, float), s.unit_normal)


def arm_shapes(arm: URModel, cell: CellShapes | None = None) -> list[Shape]:
    """The arm's link capsules, then the tool and the camera's body when the cell has them."""
    rows = CAPSULES[arm.name]
    count = {i: sum(1 for row in rows if row[0] == i) for i, *_ in rows}
    shapes, seen = [], dict.fromkeys(count, 0)
    for i, a, b, r in rows:
        key = f"{LINK_NAMES[i]}:{seen[i]}" if count[i] > 1 else ""
        seen[i] += 1
        shapes.append(Shape(LINK_NAMES[i], i, "capsule", np.array(a, float), np.array(b, float), radius=r,
                            key=key))
    if cell is not None:
        for name, body in (("tool", cell.tool), ("camera", cell.camera_body)):
            if body is not None:
                shapes.append(shape_of(name, FLANGE, body.shape))
    return shapes


@dataclass
class Distances:
    """Every pair's distance (m, surface to surface: ≤ 0 touching) with its closest points in B and the
    unit vector n from A's to B's (zero where they coincide); `names` the pairs (A, B)."""

    d: Array
    c_A: Array
    c_B: Array
    n: Array
    names: tuple[tuple[str, str], ...]

    def nearest(self) -> int:
        return int(np.argmin(self.d)) if self.d.size else -1

    def describe(self, k: int) -> str:
        """`wrist_3 vs table, 12 mm`."""
        a, b = self.names[k]
        return f"{a} vs {b}, {self.d[k] * 1e3:.0f} mm"


_KINDS = {("capsule", "capsule"): "cc", ("capsule", "plane"): "cp", ("capsule", "box"): "cb",
          ("box", "plane"): "bp", ("box", "box"): "bb"}


class CollisionModel:
    """The arm's shapes, the obstacles and the checked pairs; `distances(q)` in the arm's kinematics."""

    def __init__(self, arm: URModel, cell: CellShapes | None = None, clearance_m: float = 0.0) -> None:
        self.arm = arm
        self.clearance_m = float(clearance_m)
        self.moving = arm_shapes(arm, cell)
        self.obstacles = [shape_of(o.name, -1, o.shape) for o in (cell.obstacles if cell else ())]
        self.shapes = self.moving + self.obstacles
        candidates = [(i, len(self.moving) + k) for i, s in enumerate(self.moving) if not s.fixed
                      for k in range(len(self.obstacles))]
        candidates += [(i, j) for i in range(len(self.moving)) for j in range(i + 1, len(self.moving))
                       if abs(self.moving[i].link - self.moving[j].link) >= 2]
        self._set_pairs(candidates)
        self.skipped: list[tuple[str, str, str]] = []  # (A, B, why) of the candidates not checked
        kept = self._sampled_pairs(candidates)
        self._set_pairs(kept)

    # ------------------------------------------------------------------ pairs
    def _set_pairs(self, pairs: list[tuple[int, int]]) -> None:
        ordered = []
        for i, j in pairs:
            a, b = self.shapes[i], self.shapes[j]
            if (a.kind, b.kind) not in _KINDS:  # the plane / box always second
                i, j = j, i
            ordered.append((i, j))
        self.pairs = ordered
        self.names = tuple((self.shapes[i].name, self.shapes[j].name) for i, j in ordered)
        self.keys = tuple((self.shapes[i].id, self.shapes[j].id) for i, j in ordered)
        self._groups: dict[str, np.ndarray] = {}
        for k, (i, j) in enumerate(ordered):
            key = _KINDS[(self.shapes[i].kind, self.shapes[j].kind)]
            self._groups.setdefault(key, []).append(k)  # type: ignore[arg-type]
        self._groups = {key: np.array(v, dtype=int) for key, v in self._groups.items()}
        idx = lambda side: np.array([p[side] for p in ordered], dtype=int)  # noqa: E731
        self._A, self._B = idx(0), idx(1)
        links = np.array([s.link for s in self.shapes], dtype=int)
        # joints j (1..6) that move each side: joint j moves link i when j <= i
        self._mask_A = (np.arange(1, 7)[None, :] <= links[self._A][:, None]).astype(float)
        self._mask_B = (np.arange(1, 7)[None, :] <= links[self._B][:, None]).astype(float)
        self._radii = np.array([self.shapes[i].radius + self.shapes[j].radius for i, j in ordered])

    def _sampled_pairs(self, candidates: list[tuple[int, int]]) -> list[tuple[int, int]]:
        rng = np.random.default_rng(0)
        d = np.array([self.distances(q).d for q in rng.uniform(-np.pi, np.pi, (SAMPLES, 6))])
        kept = []
        for k, (i, j) in enumerate(self.pairs):
            lo, hi = (float(d[:, k].min()), float(d[:, k].max())) if len(d) else (0.0, 0.0)
            if hi - lo < max(self.clearance_m, 1e-9):
                self.skipped.append((*self.names[k], f"distance fixed by the arm's construction, "
                                                     f"{lo * 1e3:.0f} to {hi * 1e3:.0f} mm"))
            elif hi < self.clearance_m:
                self.skipped.append((*self.names[k], "always within the clearance"))
            else:
                kept.append((i, j))
        return kept

    # ------------------------------------------------------------------ geometry
    def world(self, frames: tuple[Array, Array]) -> list[tuple[Array, Array, Array]]:
        """Every shape's (a, b, R) in B for the link rotations and origins `frames` ((7, 3, 3), (7, 3))."""
        Rs, Os = frames
        out = []
        for s in self.shapes:
            if s.link < 0 or s.kind == "plane":
                out.append((s.a, s.b, s.R))
            elif s.kind == "capsule":
                R, o = Rs[s.link], Os[s.link]
                out.append((R @ s.a + o, R @ s.b + o, s.R))
            else:
                R, o = Rs[s.link], Os[s.link]
                out.append((R @ s.a + o, s.b, R @ s.R))
        return out

    def frames(self, q: Array) -> tuple[Array, Array]:
        """(R_Bi, o_Bi) of the DH frames 0..6 at q."""
        X = self.arm.joint_frames(q)
        return X[:, :3, :3], X[:, :3, 3]

    def distances(self, q: Array, frames: tuple[Array, Array] | None = None) -> Distances:
        frames = frames if frames is not None else self.frames(q)
        w = self.world(frames)
        P = len(self.pairs)
        d, cA, cB = np.empty(P), np.empty((P, 3)), np.empty((P, 3))
        for key, ks in self._groups.items():
            A = [w[self._A[k]] for k in ks]
            B = [w[self._B[k]] for k in ks]
            st = lambda rows, m: np.array([r[m] for r in rows])  # noqa: E731
            if key == "cc":
                r, a, b = dist.segment_segment(st(A, 0), st(A, 1), st(B, 0), st(B, 1))
            elif key == "cp":
                r, a, b = dist.segment_plane(st(A, 0), st(A, 1), st(B, 0), st(B, 1))
            elif key == "cb":
                r, a, b = dist.segment_box(st(A, 0), st(A, 1), st(B, 0), st(B, 2), st(B, 1))
            elif key == "bp":
                r, a, b = dist.box_plane(st(A, 0), st(A, 2), st(A, 1), st(B, 0), st(B, 1))
            else:
                r, a, b = dist.box_box(st(A, 0), st(A, 2), st(A, 1), st(B, 0), st(B, 2), st(B, 1))
            d[ks], cA[ks], cB[ks] = r, a, b
        gap = cB - cA
        length = np.linalg.norm(gap, axis=1)
        n = np.where((length > 1e-12)[:, None], gap / np.where(length > 1e-12, length, 1.0)[:, None], 0.0)
        for key in ("cp", "bp"):  # a plane's normal points to the free side: from the plane to A
            ks = self._groups.get(key)
            if ks is not None:
                n[ks] = -np.array([w[self._B[k]][1] for k in ks])
        return Distances(d - self._radii, cA, cB, n, self.names)

    def rates(self, D: Distances, frames: tuple[Array, Array]) -> Array:
        """g (P, 6): ḋ = g·q̇ for every pair."""
        Rs, Os = frames
        z, o = Rs[:6, :, 2], Os[:6]
        def side(c: Array, mask: Array) -> Array:
            r = c[:, None, :] - o[None]  # (P, 6, 3)
            return np.einsum("pjk,jk->pj", np.cross(r, D.n[:, None, :]), z) * mask
        return side(D.c_B, self._mask_B) - side(D.c_A, self._mask_A)

    def describe(self) -> list[str]:
        """One line per shape and a summary of the pairs (for `vservo config show`)."""
        lines = [f"{s.id} (link {s.link}): {s.describe()}" if s.link >= 0 else f"{s.id} (base frame): "
                 f"{s.describe()}" for s in self.shapes]
        lines.append(f"{len(self.pairs)} pairs checked, clearance {self.clearance_m * 1e3:g} mm")
        lines += [f"not checked: {a} vs {b} ({why})" for a, b, why in self.skipped]
        return lines


@lru_cache(maxsize=16)
def collision_model(arm_name: str, cell: CellShapes | None, clearance_m: float) -> CollisionModel:
    """The model of the arm called `arm_name` in `cell` (made once per arm, cell and clearance: its
    pairs come from SAMPLES configurations). Shared: the model holds no state."""
    from vservo.servo.kinematics import get_model

    return CollisionModel(get_model(arm_name), cell, clearance_m)
