"""The live view to a viewer that joins late (drivers/recording/live_view.py): a real WebSocket client of
the Foxglove protocol (foxglove.sdk.v1) connects after the one-shot topics were written (the camera
calibration, the config, the goal and its overlay, the scene) and subscribes to every advertised
channel: each delivers a message. The MCAP file holds each topic on one channel, the live view's copies
never."""

from __future__ import annotations

import asyncio
import json
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import websockets
from mcap.reader import make_reader

from vservo.drivers.interfaces import Frame
from vservo.drivers.recording import Recorder
from vservo.drivers.recording import channels as ch
from vservo.drivers.recording.live_view import LIVE_ONLY
from vservo.servo.collision.model import collision_model
from vservo.servo.collision.shapes import CellShapes, Obstacle, PlaneShape
from vservo.servo.kinematics import get_model
from vservo.servo.laws.base import Goal
from vservo.servo.se3 import pose_from_rotvec

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.113"
ONE_SHOT = {ch.CONFIG, ch.CALIBRATION, ch.FRAME + ch.CAMERA_INFO, ch.GOAL, ch.GOAL + ch.ANNOTATIONS,
            ch.TF_STATIC, ch.ROBOT_DESCRIPTION, ch.COLLISION, ch.STATE}
MESSAGE_DATA = 0x01  # the server's binary opcode: subscription id u32, log time u64, payload (LE)

Seen = tuple[dict[int, dict], dict[str, list[bytes]]]  # advertised channels by id, payloads by topic


async def _view(port: int, enough: Callable[[dict[int, dict], dict[str, list[bytes]]], bool],
                timeout_s: float) -> Seen:
    """Connects as the Foxglove app does, subscribes to every channel as it is advertised, and collects
    what arrives until `enough(channels, payloads)` (or timeout_s: then the caller's assertion says what
    is missing)."""
    channels: dict[int, dict] = {}
    subscribed: dict[int, str] = {}
    payloads: dict[str, list[bytes]] = {}
    deadline = time.monotonic() + timeout_s
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                  max_size=None) as ws:
        while not enough(channels, payloads) and time.monotonic() < deadline:
            try:
                msg = await asyncio.wait_for(ws.recv(), max(0.01, deadline - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(msg, str):
                op = json.loads(msg)
                if op.get("op") == "advertise":
                    new = [c for c in op["channels"] if c["id"] not in channels]
                    channels.update({c["id"]: c for c in new})
                    subs = [{"id": 1000 + c["id"], "channelId": c["id"]} for c in new]
                    subscribed.update({1000 + c["id"]: c["topic"] for c in new})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif msg[0] == MESSAGE_DATA:
                sub_id, _ = struct.unpack_from("<IQ", msg, 1)
                payloads.setdefault(subscribed[sub_id], []).append(bytes(msg[13:]))
    return channels, payloads


def view(port: int, enough: Callable[[dict[int, dict], dict[str, list[bytes]]], bool],
         timeout_s: float = 20.0) -> Seen:
    return asyncio.run(_view(port, enough, timeout_s))


def every_channel_delivered(channels: dict[int, dict], payloads: dict[str, list[bytes]]) -> bool:
    return bool(channels) and all(c["topic"] in payloads for c in channels.values())


def mcap_channels(path: Path) -> tuple[list[tuple[str, dict]], dict[str, int]]:
    """Every channel of the file (topic, metadata) and the number of messages on each topic."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    counts: dict[str, int] = {}
    for c in summary.channels.values():
        counts[c.topic] = counts.get(c.topic, 0) + summary.statistics.channel_message_counts.get(c.id, 0)
    return [(c.topic, dict(c.metadata)) for c in summary.channels.values()], counts


def test_a_viewer_that_joins_after_the_one_shot_topics_gets_every_channel(tmp_path: Path) -> None:
    from test_recording import CAM, robot_state, tag_image

    rng = np.random.default_rng(3)
    config = {"law": {"name": "ibvs", "gain": 0.7}, "camera": {"width": 320}}
    rec = Recorder(tmp_path / "live.mcap", image_encoding="jpeg", live_view=True)
    ticking = threading.Event()

    def tick(i: int) -> None:
        t = 10.0 + i / 30
        rec.write(ch.FRAME, t, Frame(tag_image(shift=i % 5), t, i, CAM))
        rec.write(ch.ROBOT_STATE, t, robot_state(i, rng))
        rec.write(ch.TWIST_CMD, t, np.zeros(6))

    def ticks() -> None:  # the loop goes on streaming while the viewer joins
        i = 1
        while not ticking.wait(1 / 30):
            tick(i)
            i += 1

    try:
        rec.write(ch.CONFIG, 9.0, config)
        rec.write(ch.CALIBRATION, 9.0, {"X_EC": np.eye(4), "camera": CAM.to_dict()})
        rec.write_scene(get_model("ur5e"), pose_from_rotvec([0, 0.05, 0.02], [0, 0, 0]), 0,
                        pose_from_rotvec([0, 0, 0.3], [np.pi, 0, 0]), t=9.0,
                        collision=collision_model("ur5e", CellShapes(obstacles=(
                            Obstacle("table", plane=PlaneShape((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))),)), 0.01))
        rec.write(ch.STATE, 9.5, {"from": "ready", "to": "servoing", "reason": "servo start"})
        tick(0)
        rec.write(ch.GOAL, 10.0, Goal(rng.random((4, 2)) * 300, rng.random(4)))
        streamer = threading.Thread(target=ticks, daemon=True)
        streamer.start()
        channels, payloads = view(rec.live_port, every_channel_delivered)
    finally:
        ticking.set()
        rec.close()
    topics = [c["topic"] for c in channels.values()]
    assert len(topics) == len(set(topics)), sorted(topics)  # each topic advertised once
    assert set(topics) >= ONE_SHOT, sorted(ONE_SHOT - set(topics))
    assert {t for t in topics if t not in payloads} == set()
    assert json.loads(payloads[ch.CONFIG][0]) == config
    # the file: one channel a topic, none of the live view's, each one-shot topic written once
    recorded, counts = mcap_channels(tmp_path / "live.mcap")
    assert sorted(t for t, _ in recorded) == sorted(set(topics))
    assert all(LIVE_ONLY not in m for _, m in recorded)
    assert {t: counts[t] for t in ONE_SHOT} == dict.fromkeys(ONE_SHOT, 1)


@pytest.mark.sim
def test_a_foxglove_client_joining_a_live_run_gets_every_advertised_channel(tmp_path: Path) -> None:
    """`vservo run --live-view` on the simulated cell (a slow law, so the run lasts): once the goal and
    the scene were published, a second viewer connects: every channel it is offered delivers."""
    path = tmp_path / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "vservo", "run", "--config", "config/sim.yaml",
                             "--live-view", "--record", str(path), "--set", f"robot.host={HOST}",
                             "--set", "record.live_view_port=0", "--set", "law.gain=0.1",
                             "--set", "camera.width=320", "--set", "camera.height=240"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    announced = threading.Event()

    def drain() -> None:
        for line in proc.stderr:
            lines.append(line)
            if "live view on ws://" in line:
                announced.set()

    threading.Thread(target=drain, daemon=True).start()
    try:
        assert announced.wait(60.0), "".join(lines)
        port = int(next(x for x in lines if "live view on ws://" in x).split("ws://127.0.0.1:")[1].split()[0])
        # the first viewer watches the advertisements until the run's goal and scene exist
        first, _ = view(port, lambda c, _: {ch.GOAL + ch.ANNOTATIONS, ch.TF_STATIC, ch.ROBOT_DESCRIPTION}
                        <= {x["topic"] for x in c.values()})
        assert ch.GOAL + ch.ANNOTATIONS in {x["topic"] for x in first.values()}, "".join(lines)
        channels, payloads = view(port, every_channel_delivered)
        assert proc.poll() is None, "the run ended before the late viewer was served"
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    advertised = [c["topic"] for c in channels.values()]
    topics = set(advertised)
    assert len(advertised) == len(topics), sorted(advertised)  # each topic advertised once
    assert topics >= ONE_SHOT, sorted(ONE_SHOT - topics)
    assert sorted(t for t in topics if t not in payloads) == []
    assert json.loads(payloads[ch.CONFIG][-1])["robot"]["host"] == HOST
    recorded, _ = mcap_channels(path)
    assert len(recorded) == len({t for t, _ in recorded}) and all(LIVE_ONLY not in m for _, m in recorded)
    assert not any("already exists" in line for line in lines), lines  # foxglove's warning of a 2nd channel
