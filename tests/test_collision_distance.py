"""The collision model's closed-form distances (servo/collision/) against MuJoCo's own collision
distance, mj_geomDistance, on the simulated cell's scene built from the same shapes: every checked pair
(link capsules, a tool capsule, a camera box, a plane, a box and a capsule obstacle) on thousands of
random joint configurations, for every supported arm, to 1e-6 m. MuJoCo places the shapes through its
own body tree (an independent forward kinematics) and measures with its own collision functions."""

from __future__ import annotations

import numpy as np
import pytest

from vservo.servo.collision.model import CollisionModel
from vservo.servo.collision.shapes import Body, BoxShape, CapsuleShape, CellShapes, Obstacle, PlaneShape
from vservo.servo.kinematics import MODELS

# ur5e_mjcf first: it sets MUJOCO_GL, which MuJoCo reads once, at its first import (in this process, the
# later tests' renderers too)
ur5e_mjcf = pytest.importorskip("vservo.sim_backends.ur5e_mjcf")
mujoco = pytest.importorskip("mujoco")

CONFIGS = 2000
# the shapes of the fault suite's cell, scaled by the arm's reach so that every arm meets them
def cell(reach: float) -> CellShapes:
    k = reach / 0.92
    return CellShapes(
        obstacles=(
            Obstacle("table", plane=PlaneShape((0.0, 0.0, -0.05 * k), (0.1, 0.0, 1.0))),
            Obstacle("fixture", box=BoxShape((-0.35 * k, 0.25 * k, 0.2 * k), (0.1 * k, 0.12 * k, 0.3 * k),
                                             (0.0, 0.0, 30.0))),
            Obstacle("post", capsule=CapsuleShape((0.3 * k, 0.3 * k, 0.0), (0.3 * k, 0.25 * k, 0.6 * k),
                                                  0.03)),
        ),
        tool=Body(capsule=CapsuleShape((0.0, 0.0, 0.0), (0.0, 0.0, 0.12), 0.025)),
        camera_body=Body(box=BoxShape((0.0, 0.05, 0.02), (0.09, 0.03, 0.03), (10.0, 0.0, 0.0))))


@pytest.mark.parametrize("name", sorted(MODELS))
def test_distances_agree_with_mujoco(name):
    arm = MODELS[name]
    shapes = cell(arm.reach_m)
    model = CollisionModel(arm, shapes, clearance_m=0.01)
    m = ur5e_mjcf.load_model(ur5e_mjcf.Scene(arm=arm, cell=shapes))
    m.opt.ccd_tolerance, m.opt.ccd_iterations = 1e-12, 1000  # MuJoCo's general convex distance, to rounding
    data = mujoco.MjData(m)
    ids = [(m.geom(f"collision:{a}").id, m.geom(f"collision:{b}").id) for a, b in model.keys]
    rng = np.random.default_rng(11)
    worst, separated, touching = 0.0, 0, 0
    for q in rng.uniform(-np.pi, np.pi, (CONFIGS, 6)):
        ur5e_mjcf.set_joints(m, data, q)
        ours = model.distances(q).d
        theirs = np.array([mujoco.mj_geomDistance(m, data, g1, g2, 10.0, None) for g1, g2 in ids])
        apart = theirs > 1e-6
        worst = max(worst, float(np.max(np.abs(ours[apart] - theirs[apart]), initial=0.0)))
        assert np.all(ours[~apart] <= 1e-6), (q, np.array(model.names)[~apart & (ours > 1e-6)])
        separated += int(apart.sum())
        touching += int((~apart).sum())
    print(f"{name}: {len(ids)} pairs, {separated} apart (worst difference {worst:.2e} m), "
          f"{touching} touching")
    assert worst < 1e-6
    assert separated > touching > 0  # most pairs apart, and the overlap branch was exercised too
