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
ḋ = n·(ċ_B − ċ_A). Link i moves with the twist (v_i, ω_i) = S_i q̇ (v_i the velocity of the link's point
at B's origin), S_i's column j ≤ i being (o_{j−1} × z_{j−1}, z_{j−1}) (z, o the joint axes and origins, as
in URModel.jacobian; zero for j > i), so a point c of it moves as ċ = v_i + ω_i × c = (S_i^v − [c]_× S_i^ω) q̇
and ḋ = g·q̇ with g = n·(P_B − P_A) for those point Jacobians P at c_B and c_A. With S_i J⁺ for S_i the same
rows map the TCP twist V (q̇ = J⁺V) to ḋ.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from vservo.servo.collision import kernels
from vservo.servo.collision.arm import CAPSULES, LINK_NAMES
from vservo.servo.collision.shapes import BoxShape, CapsuleShape, CellShapes, PlaneShape
from vservo.servo.kinematics.ur import URModel

Array = NDArray[np.float64]
Frames = tuple[Array, Array]  # CollisionModel.frames
_EYE6 = np.eye(6)
_BASE_FRAME = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]  # frame 7, [R | o]: R = I, o = 0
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


def _rows(u: Array) -> Array:
    """u as C-ordered float rows (T, n), the one layout the kernels are compiled for."""
    return np.ascontiguousarray(np.atleast_2d(u), dtype=np.float64)


@dataclass(slots=True)
class Geometry:
    """The shapes in B at one configuration: capsule ends (Nc, 2, 3), box centres (Nb, 3) and axes
    (Nb, 3, 3), bounding-sphere centres (S, 3) in shape order."""

    ends: Array
    centres: Array
    axes: Array
    spheres: Array


_KINDS = {("capsule", "capsule"): kernels.CAPSULE_CAPSULE, ("capsule", "plane"): kernels.CAPSULE_PLANE,
          ("capsule", "box"): kernels.CAPSULE_BOX, ("box", "plane"): kernels.BOX_PLANE,
          ("box", "box"): kernels.BOX_BOX}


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
        self._warm()

    # ------------------------------------------------------------------ pairs
    def _set_pairs(self, pairs: list[tuple[int, int]]) -> None:
        ordered = []
        for i, j in pairs:
            a, b = self.shapes[i], self.shapes[j]
            if (a.kind, b.kind) not in _KINDS:  # the plane / box always second
                i, j = j, i
            ordered.append((i, j))
        # grouped by kind
        ordered.sort(key=lambda p: _KINDS[(self.shapes[p[0]].kind, self.shapes[p[1]].kind)])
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
        self._box_R = np.array([b.R for b in boxes], dtype=float).reshape(-1, 3, 3)
        self._box_h = np.array([b.b for b in boxes], dtype=float).reshape(-1, 3)
        self._pl_p = np.array([p.a for p in planes], dtype=float).reshape(-1, 3)
        self._pl_n = np.array([p.b for p in planes], dtype=float).reshape(-1, 3)
        # bounding spheres (planes: radius 0, never used as spheres), in shape order
        self._sph_r = np.array([np.linalg.norm(sh.b - sh.a) / 2 + sh.radius if sh.kind == "capsule"
                                else np.linalg.norm(sh.b) if sh.kind == "box" else 0.0 for sh in shapes])
        # every point geometry() places, each on its link: the capsules' ends (a, b of each in turn),
        # then the bounding spheres' centres in shape order (a box's is its centre, a plane's its point)
        self._link = np.array([ext(sh.link) for sh in shapes], dtype=int)  # rows of link_jacobians
        centre = [0.5 * (sh.a + sh.b) if sh.kind == "capsule" else sh.a for sh in shapes]
        loc = np.concatenate([self._cap_loc.reshape(-1, 3), np.array(centre, float).reshape(-1, 3)])
        self._pt_loc = np.concatenate([loc, np.ones((len(loc), 1))], axis=1)  # homogeneous: [R | o] @ it
        self._pt_link = np.concatenate([np.repeat(self._cap_link, 2), self._link])
        self._box_sph = np.array(tables["box"], dtype=int)
        self._kind = np.array([_KINDS[(shapes[i].kind, shapes[j].kind)] for i, j in ordered], dtype=int)
        self._row_A = self._row[[i for i, _ in ordered]].astype(int)
        self._row_B = self._row[[j for _, j in ordered]].astype(int)
        self._A = np.array([p[0] for p in ordered], dtype=int)
        self._B = np.array([p[1] for p in ordered], dtype=int)
        self._plane_pair = np.array([shapes[j].kind == "plane" for _, j in ordered], dtype=bool)
        plane_of = np.array([self._row[j] if shapes[j].kind == "plane" else 0 for _, j in ordered], dtype=int)
        self._pair_pl_n = self._pl_n[plane_of] if len(planes) else np.zeros((len(ordered), 3))
        self._r_A = self._sph_r[self._A]
        self._r_AB = self._r_A + self._sph_r[self._B]
        self._link_A, self._link_B = self._link[self._A], self._link[self._B]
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

    def _warm(self) -> None:
        """Every kernel run once on this model's tables, so that none compiles on a control tick."""
        frames = self.frames(np.zeros(6))
        g, L = self.geometry(frames), self.link_jacobians(frames, _EYE6)
        self.screen(g, L, np.zeros((2, 6)))  # reach() runs the same compiled screen
        self.rates(self.distances(np.zeros(6), frames, g), L)

    # ------------------------------------------------------------------ geometry
    def frames(self, q: Array) -> Frames:
        """[R_Bi | o_Bi] (8, 3, 4) of the DH frames 0..6 at q and the base frame again as frame 7 (for
        obstacles), and the joints' columns (o_{j−1} × z_{j−1}, z_{j−1}) of the links' twist Jacobians
        (6, 6)."""
        chain = self.arm._chain(q)
        flat: list[float] = []
        for (r0, r1, r2), (o0, o1, o2) in chain:  # [R | o] by rows
            flat += (*r0, o0, *r1, o1, *r2, o2)
        cols: list[float] = []
        for (r0, r1, r2), (o0, o1, o2) in chain[:6]:  # on Python floats: cheaper than numpy on six
            z0, z1, z2 = r0[2], r1[2], r2[2]
            cols += (o1 * z2 - o2 * z1, o2 * z0 - o0 * z2, o0 * z1 - o1 * z0, z0, z1, z2)
        X = np.fromiter(flat + _BASE_FRAME, float, 96).reshape(8, 3, 4)
        return X, np.fromiter(cols, float, 36).reshape(6, 6)

    def geometry(self, frames: Frames) -> Geometry:
        """Every shape in B: capsule ends, box centres and axes, and the bounding spheres' centres."""
        points = np.empty((len(self._pt_link), 3))
        axes = np.empty((len(self._box_link), 3, 3))
        kernels.place(frames[0], self._pt_link, self._pt_loc, self._box_link, self._box_R, points, axes)
        n = 2 * len(self._cap_link)
        spheres = points[n:]
        return Geometry(points[:n].reshape(-1, 2, 3), spheres.take(self._box_sph, 0), axes, spheres)

    def link_jacobians(self, frames: Frames, J_pinv: Array | None = None) -> Array:
        """L (8, 6, 6): link i's twist (v_i, ω_i) is L[i] @ q̇ (J_pinv None: L[i] = S_i of the module's
        docstring) or L[i] @ V for the TCP twist V (L[i] = S_i J⁺). Rows 0 (the base) and 7 (the cell's
        frame) are zero: they do not move."""
        L = np.empty((8, 6, 6))
        kernels.link_jacobians(frames[1], _EYE6 if J_pinv is None else _rows(J_pinv), L)
        return L

    def screen(self, g: Geometry, L: Array, U: Array) -> tuple[Array, Array]:
        """(every pair's lower bound from the bounding spheres (exact against a plane), reach(g, L, U))."""
        lower = np.empty(len(self.pairs))
        return lower, self._screen(g, L, U, lower)

    def reach(self, g: Geometry, L: Array, u: Array) -> Array:
        """Per pair, the fastest the rates u ((6,), or (T, 6) for the largest over T of them, as L takes
        them) can close it (m/s): the relative speed of the two bounding spheres' centres plus each one's
        turn times its radius (a convex function of u: it bounds every rate between those given too)."""
        return self._screen(g, L, u, np.empty(0))

    def _screen(self, g: Geometry, L: Array, U: Array, lower: Array) -> Array:
        """The pairs' reach under U; their lower bounds into `lower` when it has a row per pair."""
        reach = np.empty(len(self.pairs))
        kernels.screen(g.spheres, L, _rows(U), self._link, self._sph_r, self._A, self._B,
                       self._pair_pl_n, self._plane_pair, self._r_A, self._r_AB, lower, reach)
        return reach

    def distances(self, q: Array, frames: Frames | None = None, g: Geometry | None = None,
                  which: Index | None = None) -> Distances:
        """The pairs' distances (all of them, or those of the increasing pair indices `which`)."""
        frames = frames if frames is not None else self.frames(q)
        g = g if g is not None else self.geometry(frames)
        idx = np.arange(len(self.pairs)) if which is None else np.asarray(which, dtype=np.intp)
        P = len(idx)
        d, c_A, c_B, n = np.empty(P), np.empty((P, 3)), np.empty((P, 3)), np.empty((P, 3))
        kernels.pair_distances(idx, self._kind, self._row_A, self._row_B, g.ends, g.centres, g.axes,
                               self._box_h, self._pl_p, self._pl_n, self._radii, d, c_A, c_B, n)
        names = self.names
        return Distances(d, c_A, c_B, n, tuple([names[k] for k in idx.tolist()]), idx)

    def rates(self, D: Distances, L: Array) -> Array:
        """(P, 6): ḋ = rates @ u for the pairs of D, u as the link Jacobians L take it (link_jacobians)."""
        out = np.empty((len(D.index), 6))
        kernels.rates(self._link_A.take(D.index), self._link_B.take(D.index), L, D.c_B, D.n, out)
        return out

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
