"""Measures the collision capsules of servo/collision/arm.py from Universal Robots' ur_description.

Usage: python scripts/measure_ur_capsules.py GIT_DIR  (a clone of UniversalRobots/
Universal_Robots_ROS2_Description; read with `git show HEAD:...`, so a bare clone does). Prints the
table for servo/collision/arm.py.

For each model and link: the link's collision mesh (config/<model>/visual_parameters.yaml
mesh_files.<part>.collision), placed as urdf/ur_macro.xacro places it (its <collision><origin>, with the
offsets of physical_parameters.yaml and visual_parameters.yaml), is expressed in vservo's DH frame i of
that link through default_kinematics.yaml's joint origins (checked constant over random joint angles).
The capsule is the smallest one, over the three DH axes as its direction (its axis through the centre of
the mesh's extent across that direction), that holds every vertex of the mesh: radius the largest distance
of a vertex from the axis, ends as close together as the caps allow. Figures are rounded outwards to the
millimetre, so each capsule still holds its mesh.

The upper arm and the forearm (links 2 and 3) are a tube between two joint housings, and their meshes
have no vertex along the tube's middle: each is three capsules, one per housing (the vertices before and
after the longest gap along the link's x axis) and the tube across the gap, its axis through the centre
and its radius reaching the farthest of the vertices within 5 mm of the gap's ends.
"""

from __future__ import annotations

import math
import struct
import subprocess
import sys

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from vservo.servo.kinematics import MODELS

JOINTS = ("shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3")
PARTS = ("base", *JOINTS)


def show(repo: str, path: str) -> bytes:
    return subprocess.run(["git", "--git-dir", repo, "show", f"HEAD:{path}"], capture_output=True,
                          check=True).stdout


def stl_vertices(data: bytes) -> np.ndarray:
    if data[:5] == b"solid" and b"facet" in data[:512]:
        return np.array([[float(v) for v in line.split()[1:4]] for line in data.decode().splitlines()
                         if line.strip().startswith("vertex")])
    n = struct.unpack("<I", data[80:84])[0]
    rec = np.frombuffer(data[84:84 + 50 * n], dtype=np.dtype([("n", "<3f4"), ("v", "<9f4"), ("a", "<u2")]))
    return rec["v"].reshape(-1, 3).astype(float)


def pose(xyz, rpy) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    X[:3, 3] = xyz
    return X


def link_frames(kin: dict, q: np.ndarray) -> list[np.ndarray]:
    """ur_description's link frames in B (base_link_inertia, which is UR's base frame `base`)."""
    X, out = np.eye(4), [np.eye(4)]
    for joint, theta in zip(JOINTS, q, strict=True):
        k = kin[joint]
        X = X @ pose([k["x"], k["y"], k["z"]], [k["roll"], k["pitch"], k["yaw"]])
        X = X @ pose([0, 0, 0], [0, 0, theta])
        out.append(X)
    return out


def fit(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    best = None
    for axis in range(3):
        u = np.eye(3)[axis]
        others = [k for k in range(3) if k != axis]
        centre = np.zeros(3)
        centre[others] = 0.5 * (points[:, others].min(0) + points[:, others].max(0))
        rho = np.linalg.norm(points[:, others] - centre[others], axis=1)
        r = math.ceil(rho.max() * 1000 - 1e-9) / 1000
        t = points[:, axis]
        cap = np.sqrt(np.maximum(r * r - rho * rho, 0.0))
        lo, hi = float(np.min(t + cap)), float(np.max(t - cap))
        if lo > hi:
            lo = hi = 0.5 * (lo + hi)
        lo, hi = math.floor(lo * 1000 + 1e-9) / 1000, math.ceil(hi * 1000 - 1e-9) / 1000
        volume = math.pi * r * r * (hi - lo) + 4.0 / 3.0 * math.pi * r ** 3
        if best is None or volume < best[0]:
            best = (volume, centre + lo * u, centre + hi * u, r)
    return best[1], best[2], best[3]


def split_tube(points: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """A tube link's three capsules: the two housings and the tube across the vertex gap along x."""
    xs = np.sort(points[:, 0])
    k = int(np.argmax(np.diff(xs)))
    lo, hi = xs[k], xs[k + 1]
    ends = [fit(points[points[:, 0] <= lo]), fit(points[points[:, 0] >= hi])]
    rims = points[(np.abs(points[:, 0] - lo) < 0.005) | (np.abs(points[:, 0] - hi) < 0.005)]
    centre = 0.5 * (rims[:, 1:].min(0) + rims[:, 1:].max(0))
    r = math.ceil(np.linalg.norm(rims[:, 1:] - centre, axis=1).max() * 1000 - 1e-9) / 1000
    tube = (np.array([lo, *centre]), np.array([hi, *centre]), r)
    return [ends[0], tube, ends[1]]


def measure(repo: str, name: str) -> list[tuple[int, tuple, tuple, float]]:
    arm = MODELS[name]
    kin = yaml.safe_load(show(repo, f"config/{name}/default_kinematics.yaml"))["kinematics"]
    meshes = yaml.safe_load(show(repo, f"config/{name}/visual_parameters.yaml"))["mesh_files"]
    offsets = yaml.safe_load(show(repo, f"config/{name}/physical_parameters.yaml"))["offsets"]
    rng = np.random.default_rng(0)
    dh_link = None
    for _ in range(5):  # X_DHi,link is constant: check it
        q = rng.uniform(-3.0, 3.0, 6)
        X = [np.linalg.inv(D) @ L for D, L in zip(arm.joint_frames(q), link_frames(kin, q), strict=True)]
        assert dh_link is None or all(np.allclose(a, b, atol=1e-6) for a, b in zip(X, dh_link, strict=True))
        dh_link = X
    half_pi = math.pi / 2
    origins = {"base": pose([0, 0, 0], [0, 0, math.pi]), "shoulder": pose([0, 0, 0], [0, 0, math.pi]),
               "upper_arm": pose([0, 0, offsets["shoulder_offset"]], [half_pi, 0, -half_pi]),
               "forearm": pose([0, 0, offsets["elbow_offset"]], [half_pi, 0, -half_pi]),
               "wrist_1": pose([0, 0, meshes["wrist_1"]["visual_offset"]], [half_pi, 0, 0]),
               "wrist_2": pose([0, 0, meshes["wrist_2"]["visual_offset"]], [0, 0, 0]),
               "wrist_3": pose([0, 0, meshes["wrist_3"]["visual_offset"]], [half_pi, 0, 0])}
    rows = []
    for i, part in enumerate(PARTS):
        v = stl_vertices(show(repo, meshes[part]["collision"]["mesh"]["path"]))
        X = dh_link[i] @ origins[part]
        points = v @ X[:3, :3].T + X[:3, 3]
        mm = lambda v: tuple(round(float(x), 3) + 0.0 for x in v)  # noqa: E731
        for a, b, r in split_tube(points) if part in ("upper_arm", "forearm") else [fit(points)]:
            rows.append((i, mm(a), mm(b), r))
    return rows


if __name__ == "__main__":
    repo = sys.argv[1]
    for name in MODELS:
        print(f'    "{name}": (')
        for i, a, b, r in measure(repo, name):
            print(f"        ({i}, {a}, {b}, {r}),")
        print("    ),")
