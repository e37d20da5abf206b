"""The collision model of an arm in its cell: the arm's link capsules (servo/collision/arm.py), the tool
and the camera's body on the flange, the cell's obstacles, and the pairs of them the safety filter keeps
apart, with their distances and how fast each distance changes with the joint rates.

Frames: every shape on link i is rigid in DH frame i of the arm's own kinematics (URModel.joint_frames),
obstacles are in the base frame B; the tool and camera body are on the flange E (frame 6). So the model
is right for every supported arm, and the TCP offset does not change it.

Pairs: each arm shape against each obstacle, and each two arm shapes at least two links apart (but the
wrist housings UR's MoveIt configuration never checks, NEVER); less the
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
Index = NDArray[np.intp]  # indices of pairs or shapes
SAMPLES = 512  # configurations that decide which arm pairs cannot change or always touch
# link pairs Universal Robots' own MoveIt configuration never checks (ur_moveit_config
# srdf/ur_macro.srdf.xacro: wrist_1_link–wrist_3_link, reason "Never"): our bounding capsules of the two
# wrist housings come within a clearance of each other where the housings themselves do not touch
NEVER = frozenset({("wrist_1", "wrist_3")})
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
    index: Index  # the pairs' indices in the model

    def nearest(self) -> int:
        return int(np.argmin(self.d)) if self.d.size else -1

    def describe(self, k: int) -> str:
        """`wrist_3 vs table, 12 mm`."""
        a, b = self.names[k]
        return f"{a} vs {b}, {self.d[k] * 1e3:.0f} mm"


def _cross(a: Array, b: Array) -> Array:
    """a × b over the last axis (np.cross's checks cost more than the product on these small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


@dataclass(slots=True)
class Geometry:
    """The shapes in B at one configuration: capsule ends (Nc, 2, 3), box centres (Nb, 3) and axes
    (Nb, 3, 3), bounding-sphere centres (S, 3) in shape order."""

    ends: Array
    centres: Array
    axes: Array
    spheres: Array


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
                       if abs(self.moving[i].link - self.moving[j].link) >= 2
                       and (self.moving[i].name, self.moving[j].name) not in NEVER]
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
        shapes = self.shapes
        # the shapes' tables: capsules, boxes, planes; `_row[i]` is shape i's row in its table
        self._row = np.zeros(len(shapes), dtype=int)
        tables: dict[str, list[int]] = {"capsule": [], "box": [], "plane": []}
        for i, sh in enumerate(shapes):
            self._row[i] = len(tables[sh.kind])
            tables[sh.kind].append(i)
        ext = lambda link: 7 if link < 0 else link  # noqa: E731  (frame 7: the base frame, identity)
        caps, boxes, planes = ([shapes[i] for i in tables[k]] for k in ("capsule", "box", "plane"))
        self._cap_link = np.array([ext(c.link) for c in caps], dtype=int)
        self._cap_loc = np.array([[c.a, c.b] for c in caps], dtype=float).reshape(-1, 2, 3)
        self._box_link = np.array([ext(b.link) for b in boxes], dtype=int)
        self._box_c = np.array([b.a for b in boxes], dtype=float).reshape(-1, 3)
        self._box_R = np.array([b.R for b in boxes], dtype=float).reshape(-1, 3, 3)
        self._box_h = np.array([b.b for b in boxes], dtype=float).reshape(-1, 3)
        self._pl_p = np.array([p.a for p in planes], dtype=float).reshape(-1, 3)
        self._pl_n = np.array([p.b for p in planes], dtype=float).reshape(-1, 3)
        # bounding spheres (planes: radius 0, never used as spheres), in shape order
        self._sph_r = np.array([np.linalg.norm(sh.b - sh.a) / 2 + sh.radius if sh.kind == "capsule"
                                else np.linalg.norm(sh.b) if sh.kind == "box" else 0.0 for sh in shapes])
        self._sph_order = np.array(tables["capsule"] + tables["box"] + tables["plane"], dtype=int)
        self._sph_inverse = np.argsort(self._sph_order)
        self._groups: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        by: dict[str, list[int]] = {}
        for k, (i, j) in enumerate(ordered):
            by.setdefault(_KINDS[(shapes[i].kind, shapes[j].kind)], []).append(k)
        for key, ks in by.items():
            kk = np.array(ks, dtype=int)
            rows_A, rows_B = self._row[[ordered[k][0] for k in ks]], self._row[[ordered[k][1] for k in ks]]
            self._groups[key] = (kk, rows_A, rows_B)
        self._A = np.array([p[0] for p in ordered], dtype=int)
        self._B = np.array([p[1] for p in ordered], dtype=int)
        self._plane_pair = np.array([shapes[j].kind == "plane" for _, j in ordered], dtype=bool)
        self._plane_of = np.array([self._row[j] if shapes[j].kind == "plane" else 0 for _, j in ordered])
        links = np.array([sh.link for sh in shapes], dtype=int)
        # joints j (1..6) that move each side: joint j moves link i when j <= i
        self._mask_A = (np.arange(1, 7)[None, :] <= links[self._A][:, None]).astype(float)
        self._mask_B = (np.arange(1, 7)[None, :] <= links[self._B][:, None]).astype(float)
        self._moves = (np.arange(1, 7)[None, :] <= links[:, None]).astype(float)  # (S, 6)
        self._radii = np.array([shapes[i].radius + shapes[j].radius for i, j in ordered])

    def _sampled_pairs(self, candidates: list[tuple[int, int]]) -> list[tuple[int, int]]:
        rng = np.random.default_rng(0)
        d = np.array([self.distances(q).d for q in rng.uniform(-np.pi, np.pi, (SAMPLES, 6))])
        kept = []
        for k, (i, j) in enumerate(self.pairs):
            lo, hi = (float(d[:, k].min()), float(d[:, k].max())) if len(d) else (0.0, 0.0)
            if hi - lo < max(self.clearance_m, 1e-9):
                self.skipped.append((*self.keys[k], f"distance fixed by the arm's construction, "
                                                     f"{lo * 1e3:.0f} to {hi * 1e3:.0f} mm"))
            elif hi < self.clearance_m:
                self.skipped.append((*self.keys[k], "always within the clearance"))
            else:
                kept.append((i, j))
        return kept

    # ------------------------------------------------------------------ geometry
    def frames(self, q: Array) -> tuple[Array, Array]:
        """(R_Bi, o_Bi) of the DH frames 0..6 at q, and the base frame again as frame 7 (for obstacles)."""
        chain = self.arm._chain(q)
        R = np.array([r for r, _ in chain] + [((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))])
        o = np.array([o for _, o in chain] + [(0.0, 0.0, 0.0)])
        return R, o

    def geometry(self, frames: tuple[Array, Array]) -> Geometry:
        """Every shape in B: capsule ends, box centres and axes, and the bounding spheres' centres."""
        R, o = frames
        Rc = R[self._cap_link]
        ends = np.einsum("nij,nkj->nki", Rc, self._cap_loc) + o[self._cap_link][:, None, :]
        Rb = R[self._box_link]
        centres = np.einsum("nij,nj->ni", Rb, self._box_c) + o[self._box_link]
        axes = Rb @ self._box_R
        spheres = np.concatenate([0.5 * (ends[:, 0] + ends[:, 1]), centres, self._pl_p])[self._sph_inverse]
        return Geometry(ends, centres, axes, spheres)

    def lower_bounds(self, g: Geometry) -> Array:
        """A lower bound of every pair's distance from the bounding spheres (exact against a plane)."""
        cA, cB = g.spheres[self._A], g.spheres[self._B]
        gap = cA - cB
        lb = np.sqrt((gap * gap).sum(1)) - self._sph_r[self._A] - self._sph_r[self._B]
        if self._plane_pair.any():
            n = self._pl_n[self._plane_of]
            above = ((cA - self._pl_p[self._plane_of]) * n).sum(1) - self._sph_r[self._A]
            lb = np.where(self._plane_pair, above, lb)
        return lb

    def sphere_jacobians(self, g: Geometry, frames: tuple[Array, Array]) -> tuple[Array, Array]:
        """(Jv, Jw), each (S, 6, 3): a shape's bounding-sphere centre moves at q̇ @ Jv[s] and turns at
        q̇ @ Jw[s], so no point of it moves faster than |q̇ @ Jv[s]| + |q̇ @ Jw[s]|·radius."""
        R, o = frames
        z = R[:6, :, 2]
        Jw = z[None] * self._moves[:, :, None]
        return _cross(Jw, g.spheres[:, None, :] - o[None, :6]), Jw

    def reach(self, J: tuple[Array, Array], qd: Array) -> Array:
        """Per pair, the fastest the joint rates qd ((6,), or (T, 6) for the largest over T of them) can
        close it (m/s): the relative speed of the two spheres' centres plus each one's turn times its
        radius (a convex function of qd: it bounds every rate between those given too)."""
        Jv, Jw = J
        qd = np.atleast_2d(qd)
        v = np.einsum("sjk,tj->tsk", Jv, qd)
        w = np.einsum("sjk,tj->tsk", Jw, qd)
        dv = v[:, self._A] - v[:, self._B]
        spin = np.sqrt((w * w).sum(-1)) * self._sph_r
        return (np.sqrt((dv * dv).sum(-1)) + spin[:, self._A] + spin[:, self._B]).max(axis=0)

    def distances(self, q: Array, frames: tuple[Array, Array] | None = None, g: Geometry | None = None,
                  which: Index | None = None) -> Distances:
        """The pairs' distances (all of them, or the pair indices `which`, in that order)."""
        frames = frames if frames is not None else self.frames(q)
        g = g if g is not None else self.geometry(frames)
        idx = np.arange(len(self.pairs)) if which is None else np.asarray(which, dtype=int)
        P = len(idx)
        d, cA, cB = np.empty(P), np.empty((P, 3)), np.empty((P, 3))
        slot = np.full(len(self.pairs), -1)
        slot[idx] = np.arange(P)
        planes = []
        for key, (ks, ra, rb) in self._groups.items():
            use = slot[ks] >= 0
            if not use.any():
                continue
            at, ra, rb = slot[ks[use]], ra[use], rb[use]
            if key == "cc":
                r, a, b = dist.segment_segment(g.ends[ra, 0], g.ends[ra, 1], g.ends[rb, 0], g.ends[rb, 1])
            elif key == "cp":
                r, a, b = dist.segment_plane(g.ends[ra, 0], g.ends[ra, 1], self._pl_p[rb], self._pl_n[rb])
                planes.append((at, self._pl_n[rb]))
            elif key == "cb":
                r, a, b = dist.segment_box(g.ends[ra, 0], g.ends[ra, 1], g.centres[rb], g.axes[rb],
                                           self._box_h[rb])
            elif key == "bp":
                r, a, b = dist.box_plane(g.centres[ra], g.axes[ra], self._box_h[ra], self._pl_p[rb],
                                         self._pl_n[rb])
                planes.append((at, self._pl_n[rb]))
            else:
                r, a, b = dist.box_box(g.centres[ra], g.axes[ra], self._box_h[ra], g.centres[rb], g.axes[rb],
                                       self._box_h[rb])
            d[at], cA[at], cB[at] = r, a, b
        gap = cB - cA
        length = np.sqrt((gap * gap).sum(1))
        ok = length > 1e-12
        n = gap / np.where(ok, length, 1.0)[:, None] * ok[:, None]
        for at, normal in planes:  # a plane's normal points to the free side: from the plane to A
            n[at] = -normal
        return Distances(d - self._radii[idx], cA, cB, n, tuple(self.names[k] for k in idx.tolist()), idx)

    def rates(self, D: Distances, frames: tuple[Array, Array]) -> Array:
        """g (P, 6): ḋ = g·q̇ for the pairs of D."""
        R, o = frames
        z, origin = R[:6, :, 2], o[:6]
        def side(c: Array, mask: Array) -> Array:
            r = c[:, None, :] - origin[None]  # (P, 6, 3)
            return (_cross(r, D.n[:, None, :]) * z[None]).sum(-1) * mask
        return side(D.c_B, self._mask_B[D.index]) - side(D.c_A, self._mask_A[D.index])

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
