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

from vservo.servo.collision import distance as dist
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


# [c]_× = Σ_k c_k _GEN[k] is the cross-product matrix ([c]_× x = c × x): _GEN[k, a, b] = ε_akb
_GEN = np.zeros((3, 3, 3))
for _a, _k, _b, _sign in ((0, 1, 2, 1.0), (1, 2, 0, 1.0), (2, 0, 1, 1.0), (0, 2, 1, -1.0), (2, 1, 0, -1.0),
                          (1, 0, 2, -1.0)):
    _GEN[_k, _a, _b] = _sign
_GEN9 = _GEN.reshape(3, 9)  # c @ _GEN9 is [c]_× flattened: one matmul for a stack of points
# link i (1..6) moves with joints 0..i−1; links 0 (the base) and 7 (the cell's frame) with none
_CHAIN = np.vstack([np.zeros(6), np.tril(np.ones((6, 6))), np.zeros(6)])
_ONES3 = np.ones(3)  # (x * y) @ _ONES3: the rows' dot products (a matmul: cheaper than einsum or sum)


@lru_cache(maxsize=8)
def _blocks(k: int) -> Array:
    """(3k, k): x @ it sums each three consecutive numbers of the rows of x."""
    return np.repeat(np.eye(k), 3, axis=0)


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
_GROUPS = ("cc", "cp", "cb", "bp", "bb")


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
        # grouped by kind (_GROUPS' order), so a sorted list of pair indices splits into slices by kind
        group = {key: g for g, key in enumerate(_GROUPS)}
        ordered.sort(key=lambda p: group[_KINDS[(self.shapes[p[0]].kind, self.shapes[p[1]].kind)]])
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
        # every point geometry() places, each on its link: the capsules' ends (a, b of each in turn),
        # then the bounding spheres' centres in shape order (a box's is its centre, a plane's its point)
        self._link = np.array([ext(sh.link) for sh in shapes], dtype=int)  # rows of link_jacobians
        centre = [0.5 * (sh.a + sh.b) if sh.kind == "capsule" else sh.a for sh in shapes]
        loc = np.concatenate([self._cap_loc.reshape(-1, 3), np.array(centre, float).reshape(-1, 3)])
        self._pt_loc = np.concatenate([loc, np.ones((len(loc), 1))], axis=1)  # homogeneous: [R | o] @ it
        self._pt_link = np.concatenate([np.repeat(self._cap_link, 2), self._link])
        self._box_sph = np.array(tables["box"], dtype=int)
        kinds = [_KINDS[(shapes[i].kind, shapes[j].kind)] for i, j in ordered]
        self._group_starts = np.array([sum(_GROUPS.index(k) < g for k in kinds) for g in range(len(_GROUPS))]
                                      + [len(kinds)], dtype=int)
        self._row_A = self._row[[i for i, _ in ordered]].astype(int)
        self._row_B = self._row[[j for _, j in ordered]].astype(int)
        self._A = np.array([p[0] for p in ordered], dtype=int)
        self._B = np.array([p[1] for p in ordered], dtype=int)
        self._plane_pair = np.array([shapes[j].kind == "plane" for _, j in ordered], dtype=bool)
        plane_of = np.array([self._row[j] if shapes[j].kind == "plane" else 0 for _, j in ordered], dtype=int)
        self._pair_pl_n = self._pl_n[plane_of] if len(planes) else np.zeros((len(ordered), 3))
        self._r_A = self._sph_r[self._A]
        self._AB = np.concatenate([self._A, self._B])  # the pairs' shapes: A's, then B's
        self._r_AB = self._r_A + self._sph_r[self._B]
        self._any_plane = bool(self._plane_pair.any())
        self._link_AB = np.stack([self._link[self._A], self._link[self._B]])  # (2, P)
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
        Ro = frames[0]
        pts = np.einsum("nij,nj->ni", Ro.take(self._pt_link, 0), self._pt_loc)
        n = 2 * len(self._cap_link)
        spheres = pts[n:]
        return Geometry(pts[:n].reshape(-1, 2, 3), spheres.take(self._box_sph, 0),
                        Ro.take(self._box_link, 0)[:, :, :3] @ self._box_R, spheres)

    def _lower(self, gap: Array, length: Array) -> Array:
        """A lower bound of every pair's distance from the bounding spheres (exact against a plane), from
        the differences c_A − c_B of the pairs' sphere centres (a plane's: its point) and their lengths."""
        lb = length - self._r_AB
        if self._any_plane:
            return np.where(self._plane_pair, (gap * self._pair_pl_n) @ _ONES3 - self._r_A, lb)
        return lb

    def screen(self, g: Geometry, J: Array, U: Array) -> tuple[Array, Array]:
        """(every pair's lower bound from the bounding spheres (exact against a plane), reach(J, U)) in one
        pass over the pairs: the shapes' sphere centres and centre velocities side by side, taken to the
        pairs at once."""
        return self._reach(J, U, g.spheres)

    def link_jacobians(self, frames: Frames, J_pinv: Array | None = None) -> Array:
        """L (8, 6, 6): link i's twist (v_i, ω_i) is L[i] @ q̇ (J_pinv None: L[i] = S_i of the module's
        docstring) or L[i] @ V for the TCP twist V (L[i] = S_i J⁺). Rows 0 (the base) and 7 (the cell's
        frame) are zero: they do not move."""
        cols = frames[1]  # joint j's column of every S_i, (6, 6)
        rows = J_pinv if J_pinv is not None else _EYE6
        return (_CHAIN @ (cols[:, :, None] * rows[:, None, :]).reshape(6, 36)).reshape(8, 6, 6)

    def sphere_jacobians(self, g: Geometry, L: Array) -> Array:
        """(S, 6, 6): a shape's bounding-sphere centre moves at (J[s] @ u)[:3] and turns at
        (J[s] @ u)[3:] (u as L's), so no point of it moves faster than the first's norm plus the
        second's times the radius."""
        J = L.take(self._link, 0)
        J[:, :3] -= (g.spheres @ _GEN9).reshape(-1, 3, 3) @ J[:, 3:]
        return J

    def reach(self, J: Array, u: Array) -> Array:
        """Per pair, the fastest the rates u ((6,), or (T, 6) for the largest over T of them, as the
        sphere Jacobians J take them) can close it (m/s): the relative speed of the two spheres' centres
        plus each one's turn times its radius (a convex function of u: it bounds every rate between
        those given too)."""
        return self._reach(J, u, None)[1]

    def _reach(self, J: Array, u: Array, centres: Array | None) -> tuple[Array, Array]:
        """reach(J, u), with the lower bounds of the spheres at `centres` when given (else empty)."""
        U = np.atleast_2d(u)
        T, P = len(U), len(self.pairs)
        vw = U @ J.transpose(0, 2, 1)  # (S, T, 6): each sphere's (v, ω) under each twist
        w = vw[:, :, 3:]
        spin = np.sqrt((w * w) @ _ONES3) * self._sph_r[:, None]  # (S, T)
        # per shape [centre,] v_1 .. v_T, each three numbers: the pairs' differences at once, and their
        # lengths by one matmul with the block sums _blocks(k)
        v = vw[:, :, :3] if centres is None else np.concatenate([centres[:, None, :], vw[:, :, :3]], axis=1)
        X = v.reshape(len(v), -1)
        Y = X.take(self._AB, 0)
        diff = Y[:P] - Y[P:]
        length = np.sqrt((diff * diff) @ _blocks(X.shape[1] // 3))
        Z = spin.take(self._AB, 0)
        c = 0 if centres is None else 1
        fastest = length[:, c:] + Z[:P] + Z[P:]
        out = fastest[:, 0]
        for t in range(1, T):  # np.maximum pairwise: a fraction of max(axis=1)'s cost here
            out = np.maximum(out, fastest[:, t])
        return (self._lower(diff[:, :3], length[:, 0]) if centres is not None else np.empty(0)), out

    def distances(self, q: Array, frames: Frames | None = None, g: Geometry | None = None,
                  which: Index | None = None) -> Distances:
        """The pairs' distances (all of them, or those of the increasing pair indices `which`)."""
        frames = frames if frames is not None else self.frames(q)
        g = g if g is not None else self.geometry(frames)
        idx = np.arange(len(self.pairs)) if which is None else np.asarray(which, dtype=int)
        cuts = np.searchsorted(idx, self._group_starts).tolist()
        E = g.ends.reshape(-1, 3)  # capsule c's ends are rows 2c, 2c + 1

        def ends(row: Index) -> tuple[Array, Array]:
            return E.take(2 * row, 0), E.take(2 * row + 1, 0)

        def box(row: Index) -> tuple[Array, Array, Array]:
            return g.centres.take(row, 0), g.axes.take(row, 0), self._box_h.take(row, 0)

        parts = []
        for key, lo, hi in zip(_GROUPS, cuts[:-1], cuts[1:], strict=True):
            if lo == hi:
                continue
            k = idx[lo:hi]
            ra, rb = self._row_A[k], self._row_B[k]
            if key == "cc":
                r, a, b = dist.segment_segment(*ends(ra), *ends(rb))
            elif key == "cp":
                normal = self._pl_n.take(rb, 0)
                r, a, b = dist.segment_plane(*ends(ra), self._pl_p.take(rb, 0), normal)
            elif key == "cb":
                r, a, b = dist.segment_box(*ends(ra), *box(rb))
            elif key == "bp":
                normal = self._pl_n.take(rb, 0)
                r, a, b = dist.box_plane(*box(ra), self._pl_p.take(rb, 0), normal)
            else:
                r, a, b = dist.box_box(*box(ra), *box(rb))
            if key in ("cp", "bp"):  # a plane's normal points to the free side: from the plane to A
                n = -normal
            else:  # r is |b − a|
                ok = r > 1e-12
                n = (b - a) * (ok / np.where(ok, r, 1.0))[:, None]
            parts.append((r, a, b, n))
        if len(parts) == 1:
            (d, cA, cB, n), = parts
        elif parts:
            d, cA, cB, n = (np.concatenate(x) for x in zip(*parts, strict=True))
        else:
            d, cA, cB, n = np.empty(0), np.empty((0, 3)), np.empty((0, 3)), np.empty((0, 3))
        names = self.names
        return Distances(d - self._radii[idx], cA, cB, n, tuple([names[k] for k in idx.tolist()]), idx)

    def rates(self, D: Distances, L: Array) -> Array:
        """(P, 6): ḋ = rates @ u for the pairs of D, u as the link Jacobians L take it (link_jacobians)."""
        # ḋ = n·(ċ_B − ċ_A) = n·(Δv + Δω × c_B) + n·(ω_A × (c_B − c_A)), and the last term is zero
        # (c_B − c_A is along n): the point Jacobian at c_B of B's twist relative to A's, L_B − L_A
        links = self._link_AB.take(D.index, 1)
        dL = L.take(links[1], 0) - L.take(links[0], 0)
        P = dL[:, :3] - (D.c_B @ _GEN9).reshape(-1, 3, 3) @ dL[:, 3:]
        return np.einsum("pi,pij->pj", D.n, P)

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
