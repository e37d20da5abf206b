"""The camera twist -> speedL twist conversion against a finite rigid motion of the arm."""

import numpy as np

from vservo.daemon.pipeline import camera_twist_to_speedl
from vservo.servo.se3 import exp_se3, exp_so3, make_pose, pose_from_rotvec


def test_speedl_twist_moves_the_camera_as_commanded():
    rng = np.random.default_rng(3)
    for _ in range(10):
        X_BE = pose_from_rotvec(rng.normal(size=3) * 0.5, rng.normal(size=3))
        X_EC = pose_from_rotvec([0.01, 0.05, 0.03], [0.1, -0.2, 0.3])
        V_C = rng.normal(size=6)
        V_B = camera_twist_to_speedl(V_C, X_BE, X_EC)
        dt = 1e-6
        # speedL semantics: the TCP point moves at v, the flange rotates at ω, both in base axes
        X_BE_next = make_pose(exp_so3(V_B[3:] * dt) @ X_BE[:3, :3], X_BE[:3, 3] + V_B[:3] * dt)
        camera_by_speedl = X_BE_next @ X_EC
        camera_by_body_twist = X_BE @ X_EC @ exp_se3(V_C, dt)
        np.testing.assert_allclose(camera_by_speedl, camera_by_body_twist, atol=1e-11)
