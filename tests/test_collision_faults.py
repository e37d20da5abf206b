"""The fault suite's collision cases (sim_backends/harness/faults/collision.py) on the emulator and the
rendered camera, the robot behind the supervised link: the camera driven toward the table, the elbow
into a fixture while the TCP stays inside its box, the wrist folded toward the base. Each run must end in
safety:collision-ahead naming the right pair, and no checked pair may ever come closer than the clearance
over the whole run, judged from the emulator's own joint angles by our distances and by MuJoCo's."""

from __future__ import annotations

from pathlib import Path

import pytest

from vservo.sim_backends.harness.faults.collision import COLLISION_CASES
from vservo.sim_backends.harness.faults.suite import suite_on

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.120"
pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def results():
    with suite_on(HOST, REPO / "config" / "sim.yaml") as suite:
        yield {name: suite.run_collision(name) for name in COLLISION_CASES}


@pytest.mark.parametrize("case", COLLISION_CASES)
def test_the_arm_stops_before_the_clearance_with_the_pair_named(results, case):
    r = results[case]
    print(r.to_json())
    assert r.end_reason == "safety:collision-ahead", r
    assert r.right_pair, r
    assert r.samples > 500, r  # the emulator's joints were watched through the run
    assert r.tcp_in_box, r  # the workspace walls never had to act: the collision stage stopped it
    # never closer than the clearance, by both methods; and it did come near (the stage stopped it)
    assert r.min_distance_m >= r.clearance_m, r
    assert r.min_distance_mujoco_m >= r.clearance_m - 1e-9, r
    assert r.min_distance_m < 3 * r.clearance_m, r
