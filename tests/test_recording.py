"""Recorder and reader: exact round trips of the project's types, crash tolerance (truncation, kill -9),
corrupt files, the replay drivers and the live view."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

from vservo.drivers.apriltag_cv import ArucoTagDetector
from vservo.drivers.interfaces import Detection, Detections, Frame, RobotState
from vservo.drivers.recording import Recorder, default_run_path, read_recording
from vservo.drivers.recording import channels as ch
from vservo.drivers.recording.replay import END_OF_RECORDING, ReplayCamera, ReplayRobot
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import HardwareError, InputError
from vservo.servo.laws.base import Goal, LawOutput
from vservo.servo.se3 import pose_from_rotvec

REPO = Path(__file__).resolve().parents[1]
CAM = PinholeCamera(400.0, 401.0, 159.5, 119.5, 320, 240, (0.01, -0.002, 0.0, 0.0, 0.0))


def tag_image(tag_id: int = 0, shift: float = 0.0) -> np.ndarray:
    """An RGB 320x240 image with a 36h11 tag drawn by OpenCV, moved by `shift` px."""
    marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11),
                                           tag_id, 80, borderBits=1)
    img = np.full((240, 320), 255, np.uint8)
    M = np.array([[1.0, 0.1, 100.0 + shift], [-0.05, 1.0, 70.0 + 0.5 * shift]])
    warped = cv2.warpAffine(marker, M, (320, 240), flags=cv2.INTER_LINEAR, borderValue=255)
    mask = cv2.warpAffine(np.ones_like(marker), M, (320, 240), flags=cv2.INTER_NEAREST)
    img[mask > 0] = warped[mask > 0]
    return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)


def robot_state(i: int, rng: np.random.Generator) -> RobotState:
    X_BE = pose_from_rotvec(rng.normal(size=3), rng.normal(size=3) * 0.5)
    return RobotState(q=rng.normal(size=6), qd=rng.normal(size=6), X_BE=X_BE, V_B=rng.normal(size=6),
                      timestamp=0.002 * i + 1e-9 * rng.random(), t_received=10.0 + i / 30 + 1e-7,
                      safety_mode=1, protective_stopped=bool(i % 2))


def write_run(path: Path, n: int = 5, encoding: str = "raw", **kw) -> list[dict]:
    """A hand-made run of `n` ticks written as the loop writes it; returns what went in, per tick."""
    rng = np.random.default_rng(7)
    detector = ArucoTagDetector(tag_size_m=0.05)
    written = []
    with Recorder(path, image_encoding=encoding, **kw) as rec:
        rec.write(ch.CONFIG, 9.0, {"law": {"name": "ibvs", "gain": 0.7}, "camera": {"width": 320}})
        rec.write(ch.CALIBRATION, 9.0, {"X_EC": np.eye(4), "camera": CAM.to_dict()})
        for i in range(n):
            t = 10.0 + i / 30 + 1e-7 * rng.random()  # not a multiple of 1 ns: t must survive exactly
            depth = rng.random((240, 320)).astype(np.float32) if i % 2 else None
            frame = Frame(tag_image(shift=2.0 * i), t, 100 + i, CAM, depth_m=depth)
            dets = detector.detect(frame)
            state = robot_state(i, rng)
            goal = Goal(rng.random((4, 2)) * 300, rng.random(4), pose_from_rotvec([0, 0, 0.3], [np.pi, 0, 0]))
            law = LawOutput(rng.normal(size=6), float(rng.random()), {"cond": float(rng.random())})
            raw, cmd = rng.normal(size=6), (rng.normal(size=6) if i < n - 1 else None)
            for topic, msg in [(ch.FRAME, frame), (ch.DETECTIONS, dets), (ch.ROBOT_STATE, state),
                               (ch.GOAL, goal), (ch.LAW, law), (ch.TWIST_RAW, raw), (ch.TWIST_CMD, cmd)]:
                rec.write(topic, t, msg)
            written.append({"frame": frame, "dets": dets, "state": state, "goal": goal, "law": law,
                            "raw": raw, "cmd": cmd})
        rec.write(ch.STOP, 11.0, {"reason": "converged"})
    return written


def assert_same_array(a, b):
    if a is None or b is None:
        assert a is None and b is None
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape
    assert a.tobytes() == b.tobytes()  # bit-identical, not approximately equal


def test_raw_round_trip_is_bit_identical(tmp_path):
    path = tmp_path / "run.mcap"
    written = write_run(path)
    rec = read_recording(path)
    assert rec.complete and rec.problem is None and rec.image_encoding == "raw"
    assert rec.first(ch.CONFIG) == {"law": {"name": "ibvs", "gain": 0.7}, "camera": {"width": 320}}
    assert rec.first(ch.CALIBRATION)["X_EC"] == np.eye(4).tolist()
    assert rec.values(ch.STOP) == [{"reason": "converged"}]
    ticks = rec.ticks()
    assert len(ticks) == len(written)
    for tick, w in zip(ticks, written, strict=True):
        f, wf = tick.frame, w["frame"]
        assert (f.seq, f.t_capture, f.camera) == (wf.seq, wf.t_capture, wf.camera)
        assert_same_array(f.image, wf.image)
        assert_same_array(f.depth_m, wf.depth_m)
        d, wd = tick.get(ch.DETECTIONS), w["dets"]
        assert (d.frame_seq, d.t_capture, [t.tag_id for t in d.tags]) == (
            wd.frame_seq, wd.t_capture, [t.tag_id for t in wd.tags])
        assert [t.tag_id for t in d.tags] == [0]  # the detector really saw the drawn tag
        for t, wt in zip(d.tags, wd.tags, strict=True):
            assert_same_array(t.corners, wt.corners)
            assert len(t.poses_CT) == len(wt.poses_CT) == 2
            for X, wX in zip(t.poses_CT, wt.poses_CT, strict=True):
                assert_same_array(X, wX)
            assert t.reprojection_errors_px == wt.reprojection_errors_px
        s, ws = tick.get(ch.ROBOT_STATE), w["state"]
        for name in ("q", "qd", "X_BE", "V_B"):
            assert_same_array(getattr(s, name), getattr(ws, name))
        assert (s.timestamp, s.t_received, s.protective_stopped) == (ws.timestamp, ws.t_received,
                                                                       ws.protective_stopped)
        g = tick.get(ch.GOAL)
        for name in ("points_px", "depths_m", "X_DT"):
            assert_same_array(getattr(g, name), getattr(w["goal"], name))
        law = tick.get(ch.LAW)
        assert_same_array(law.V_C, w["law"].V_C)
        assert (law.error_px, law.diagnostics) == (w["law"].error_px, w["law"].diagnostics)
        assert_same_array(tick.get(ch.TWIST_RAW), w["raw"])
        assert_same_array(tick.get(ch.TWIST_CMD), w["cmd"])


def test_jpeg_recording_keeps_detections_within_a_fraction_of_a_pixel(tmp_path):
    """JPEG is lossy: the tag detected on the decoded frame stays within 0.3 px of the original."""
    path = tmp_path / "run.mcap"
    written = write_run(path, n=3, encoding="jpeg")
    rec = read_recording(path)
    assert rec.image_encoding == "jpeg"
    detector = ArucoTagDetector(tag_size_m=0.05)
    for frame, w in zip(rec.frames, written, strict=True):
        assert frame.image.shape == w["frame"].image.shape and frame.image.dtype == np.uint8
        again = detector.detect(frame).find(0)
        assert again is not None
        assert np.max(np.abs(again.corners - w["dets"].find(0).corners)) < 0.3


def test_foxglove_companion_topics_are_written_with_foxglove_schemas(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "run.mcap"
    write_run(path, n=2, encoding="jpeg")
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    schema_of = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert schema_of[ch.FRAME] == "foxglove.CompressedImage"
    assert schema_of[ch.FRAME + ch.CAMERA_INFO] == "foxglove.CameraCalibration"
    assert schema_of[ch.FRAME + ch.DEPTH] == "foxglove.RawImage"
    assert schema_of[ch.DETECTIONS + ch.ANNOTATIONS] == "foxglove.ImageAnnotations"
    assert schema_of[ch.GOAL + ch.ANNOTATIONS] == "foxglove.ImageAnnotations"
    assert schema_of[ch.TF] == "foxglove.FrameTransforms"
    assert schema_of[ch.ROBOT_STATE] == ch.S_ROBOT_STATE


def test_existing_path_and_bad_encoding_are_input_errors(tmp_path):
    path = tmp_path / "run.mcap"
    path.write_bytes(b"x")
    with pytest.raises(InputError, match="already exists"):
        Recorder(path)
    with pytest.raises(InputError, match="image_encoding"):
        Recorder(tmp_path / "other.mcap", image_encoding="png")
    assert default_run_path(tmp_path / "runs").parent == tmp_path / "runs"


# -- damage ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def good_run(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("good") / "run.mcap"
    write_run(path, n=6, flush_interval_s=0.0)  # one chunk per message: many cut points
    return path


def test_truncation_anywhere_gives_one_clear_error_and_salvage_gives_a_prefix(good_run, tmp_path):
    data = good_run.read_bytes()
    full = read_recording(good_run)
    topics = [e.topic for e in full.entries]
    for frac in (0.02, 0.2, 0.45, 0.7, 0.9, 0.999):
        cut = tmp_path / f"cut-{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        with pytest.raises(InputError, match=rf"{cut.name}: truncated or corrupt recording: "):
            read_recording(cut)
        try:
            part = read_recording(cut, salvage=True)
        except InputError:
            assert frac < 0.1  # nothing readable yet that early
            continue
        assert not part.complete and part.problem
        n = len(part.entries)
        assert 0 < n <= len(full.entries)
        assert [e.topic for e in part.entries] == topics[:n]
        for a, b in zip(part.frames, full.frames, strict=False):
            assert a.seq == b.seq and a.image.tobytes() == b.image.tobytes()


@pytest.mark.parametrize("damage", ["flip", "garbage", "empty", "header-only"])
def test_corrupt_files_give_input_error(good_run, tmp_path, damage):
    data = bytearray(good_run.read_bytes())
    if damage == "flip":
        mid = len(data) // 2
        data[mid: mid + 64] = bytes(b ^ 0xFF for b in data[mid: mid + 64])
    elif damage == "garbage":
        data = bytearray(b"this is not a recording\n" * 10)
    elif damage == "empty":
        data = bytearray()
    else:
        data = data[:8]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"bad\.mcap: truncated or corrupt recording"):
        read_recording(bad)


def test_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="no such recording"):
        read_recording(tmp_path / "nope.mcap")


_WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from vservo.drivers.recording import Recorder
    from vservo.drivers.interfaces import Frame
    from vservo.servo.camera import PinholeCamera
    cam = PinholeCamera(100.0, 100.0, 79.5, 59.5, 160, 120)
    rec = Recorder(sys.argv[1], image_encoding="raw", flush_interval_s=0.02)
    rec.write("/vservo/config", 0.0, {"k": 1})
    i = 0
    while True:
        img = np.full((120, 160), i % 256, np.uint8)
        rec.write("/camera/image", 1.0 + i / 30, Frame(img, 1.0 + i / 30, i, cam))
        rec.write("/vservo/twist_cmd", 1.0 + i / 30, np.full(6, float(i)))
        i += 1
        if i == 40:
            print("ready", flush=True)
        time.sleep(0.002)
""")


def test_kill_9_mid_run_leaves_a_file_readable_up_to_its_last_chunk(tmp_path):
    path = tmp_path / "crash.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], cwd=REPO, stdout=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert proc.stdout.readline().strip() == "ready"
    finally:
        proc.kill()  # SIGKILL: no close(), no footer
        proc.wait(timeout=10)
    with pytest.raises(InputError, match="truncated or corrupt recording: ends without a footer"):
        read_recording(path)
    rec = read_recording(path, salvage=True)
    assert not rec.complete
    assert rec.first(ch.CONFIG) == {"k": 1}
    seqs = [f.seq for f in rec.frames]
    assert len(seqs) >= 30 and seqs == list(range(len(seqs)))
    for f in rec.frames:
        assert int(f.image[0, 0]) == f.seq % 256
    twists = rec.values(ch.TWIST_CMD)
    assert [float(v[0]) for v in twists[: len(seqs)]] == [float(s) for s in seqs[: len(twists)]]


# -- replay drivers ---------------------------------------------------------------------------------

def test_replay_drivers_serve_recorded_ticks_and_keep_commands(good_run):
    rec = read_recording(good_run)
    cam = ReplayCamera(rec)
    robot = ReplayRobot(cam)
    robot.connect()
    with pytest.raises(HardwareError):
        robot.state()  # no frame read yet: no tick to take the state from
    expected = rec.ticks()
    for i, tick in enumerate(expected):
        frame = cam.read(0.1)
        assert frame is tick.frame and cam.camera == frame.camera
        assert robot.state() is tick.get(ch.ROBOT_STATE)
        assert robot.state().t_received == expected[i].get(ch.ROBOT_STATE).t_received
        robot.command_twist(np.full(6, i * 0.1), 0.5)
    robot.stop(2.0)
    with pytest.raises(HardwareError) as info:
        cam.read(0.1)
    assert info.value.reason == END_OF_RECORDING
    assert [c.tick for c in robot.commands] == [*range(len(expected)), len(expected) - 1]
    assert robot.commands[-1].V_B is None and robot.commands[-1].accel == 2.0
    np.testing.assert_array_equal(robot.commands[2].V_B, np.full(6, 0.2))


# -- live view ------------------------------------------------------------------------------------

def test_live_view_serves_the_same_channels_over_websocket(tmp_path):
    import asyncio

    import websockets

    rec = Recorder(tmp_path / "live.mcap", image_encoding="jpeg", live_view=True)
    try:
        port = rec.live_port
        assert port

        async def advertised() -> set[str]:
            async with websockets.connect(f"ws://127.0.0.1:{port}",
                                          subprotocols=["foxglove.sdk.v1"]) as ws:
                rng = np.random.default_rng(1)
                rec.write(ch.FRAME, 1.0, Frame(tag_image(), 1.0, 0, CAM))
                rec.write(ch.ROBOT_STATE, 1.0, robot_state(0, rng))
                rec.write(ch.TWIST_CMD, 1.0, np.zeros(6))
                topics: set[str] = set()
                while not {ch.FRAME, ch.ROBOT_STATE, ch.TWIST_CMD} <= topics:
                    msg = await asyncio.wait_for(ws.recv(), timeout=5)
                    if isinstance(msg, str) and json.loads(msg).get("op") == "advertise":
                        topics |= {c["topic"] for c in json.loads(msg)["channels"]}
                return topics

        topics = asyncio.run(advertised())
        assert ch.FRAME + ch.CAMERA_INFO in topics and ch.TF in topics
    finally:
        rec.close()
    assert read_recording(tmp_path / "live.mcap").values(ch.TWIST_CMD)[0].tolist() == [0.0] * 6


def test_detections_and_state_types_are_recorded_not_stringified(tmp_path):
    """A message of an unsupported type is refused, not silently stringified."""
    with Recorder(tmp_path / "r.mcap") as rec, pytest.raises(InputError, match="cannot record a set"):
        rec.write("/x", 0.0, {1, 2})
    d = Detections(1, 0.5, [Detection(4, np.arange(8.0).reshape(4, 2))])
    with Recorder(tmp_path / "d.mcap") as rec:
        rec.write(ch.DETECTIONS, 0.5, d)
    back = read_recording(tmp_path / "d.mcap").first(ch.DETECTIONS)
    assert back.find(4).corners.tolist() == d.tags[0].corners.tolist() and back.find(4).poses_CT == []


# -- CLI ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("command", ["replay", "plot"])
def test_cli_on_a_truncated_recording_is_one_line_and_exit_2(good_run, tmp_path, command):
    cut = tmp_path / "cut.mcap"
    data = good_run.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    args = [command, str(cut)] + (["--out", str(tmp_path / "plots")] if command == "plot" else ["--json"])
    proc = subprocess.run([sys.executable, "-m", "vservo", *args], cwd=REPO, capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"vservo: error: {cut}: truncated or corrupt recording: ")
    assert "--salvage" in lines[0]


def test_cli_on_garbage_and_missing_files(tmp_path, capsys):
    from vservo.daemon.cli import main

    garbage = tmp_path / "notes.mcap"
    garbage.write_text("hello")
    assert main(["replay", str(garbage)]) == 2
    assert main(["replay", str(tmp_path / "missing.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"vservo: error: {garbage}: truncated or corrupt recording: not an MCAP file",
                   f"vservo: error: {tmp_path / 'missing.mcap'}: no such recording"]


def test_plot_writes_the_four_pngs(good_run, tmp_path, capsys):
    from vservo.daemon.cli import main

    out = tmp_path / "plots"
    assert main(["plot", str(good_run), "--out", str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["frames"] == 6
    names = sorted(Path(f).name for f in result["files"])
    assert names == ["camera_path_3d.png", "feature_errors.png", "feature_paths.png", "twists.png"]
    for f in result["files"]:
        img = cv2.imread(f)
        assert img is not None and img.shape[0] > 300 and img.std() > 5  # a real picture, not blank


# -- simulated runs: committed fixtures and a fresh record-then-replay -------------------------------

FIXTURES = REPO / "tests" / "fixtures"
REGENERATE = ("the pipeline's commands differ from the recorded ones: if a change to the detector, laws or "
              "safety filter meant that, rerun tests/fixtures/make_fixtures.py")


def _load_make_fixtures():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_fixtures", FIXTURES / "make_fixtures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def fresh_run(tmp_path_factory):
    """A small simulated run recorded here, now (raw images): its replay on this machine is bit for bit."""
    path = tmp_path_factory.mktemp("fresh") / "run.mcap"
    summary = _load_make_fixtures().record_sim_run(path, "127.0.0.53", "raw", 1.0)
    assert summary.recording == str(path) and summary.iterations >= 5, summary
    return path, summary


def _replay_cli(capsys, *argv: str) -> tuple[int, dict, str]:
    from vservo.daemon.cli import main

    code = main(["replay", *argv, "--json"])
    captured = capsys.readouterr()
    return code, json.loads(captured.out), captured.err


@pytest.mark.numerics
@pytest.mark.parametrize("name", ["sim_ibvs_raw.mcap", "sim_ibvs_jpeg.mcap"])
def test_committed_sim_recordings_replay_on_any_cpu(name, capsys):
    """A recording made on another machine replays within the tolerance, which is far above another
    CPU's rounding (every SIMD path off and another BLAS core type move these twists by under 1e-14
    m/s) and far below a change of the pipeline (test_replay_within_tolerance_still_catches_a_change);
    bit for bit when this machine's numeric environment is the recording's."""
    from vservo.daemon.app.replay import TOLERANCE
    from vservo.drivers.recording.environment import numeric_environment

    code, report, _ = _replay_cli(capsys, str(FIXTURES / name))
    assert report["frames"] >= 20 and report["commands"] == report["frames"]
    assert report["tick_times"] == "recorded"
    assert report["detections"] == ("recorded" if "jpeg" in name else "rerun")
    same = read_recording(FIXTURES / name).environment == numeric_environment()
    assert report["comparison"] == ("bitwise" if same else "tolerance"), report
    assert report["commands_match"] and report["raw_match"] and code == 0, REGENERATE
    assert report["max_abs_diff"] <= (0.0 if same else TOLERANCE)


def test_committed_sim_recording_is_a_real_servo_run():
    """The fixture is worth replaying: the tag is seen in every frame, the arm is commanded to move, the
    image error falls, and the recorded robot states move with the commands."""
    rec = read_recording(FIXTURES / "sim_ibvs_raw.mcap")
    config = rec.first(ch.CONFIG)
    ticks = rec.ticks()
    assert all(t.get(ch.DETECTIONS).find(config["target"]["tag_id"]) is not None for t in ticks)
    cmds = np.array([t.get(ch.TWIST_CMD) for t in ticks])
    assert np.all(np.linalg.norm(cmds[:, :3], axis=1) > 1e-3)
    errors = [t.get(ch.LAW).error_px for t in ticks]
    assert errors[-1] < 0.8 * errors[0]
    p = np.array([t.get(ch.ROBOT_STATE).X_BE[:3, 3] for t in ticks])
    assert np.linalg.norm(p[-1] - p[0]) > 1e-3
    assert rec.first(ch.GOAL) is not None and rec.first(ch.CALIBRATION)["X_EC"] is not None
    assert rec.environment is not None and rec.environment["numpy"]


@pytest.mark.sim
@pytest.mark.numerics
def test_record_a_simulated_run_and_replay_it(fresh_run, replays_bit_for_bit):
    """`vservo run --record` on the simulator, then replay on the same machine: the same commands bit for
    bit; with another gain the replay notices (the comparison can fail)."""
    replays_bit_for_bit(*fresh_run)


@pytest.mark.sim
@pytest.mark.numerics
def test_a_salvaged_crashed_run_replays_up_to_its_last_chunk(fresh_run, tmp_path, capsys):
    path, summary = fresh_run
    data = path.read_bytes()
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    from vservo.daemon.cli import main

    assert main(["replay", str(cut), "--json"]) == 2
    capsys.readouterr()
    code, report, _ = _replay_cli(capsys, str(cut), "--salvage")
    assert code == 0 and report["comparison"] == "bitwise", report
    assert not report["complete"] and 3 < report["commands"] < summary.iterations and report["commands_match"]


@pytest.mark.sim
@pytest.mark.numerics
def test_a_recording_from_another_numeric_environment_replays_within_the_tolerance(fresh_run, tmp_path,
                                                                                   capsys):
    """The same run, its environment record saying another CPU made it: compared within the tolerance,
    said so in one line and in --json, exit 0; forced bit for bit it still matches (it was made here)."""
    from vservo.daemon.app.replay import TOLERANCE

    path, _ = fresh_run
    def other_cpu(name: str, m: dict) -> dict:
        return {**m, "numpy_simd": "X86_V2 X86_V3"} if name == "vservo.environment" else m

    other = rewrite(path, tmp_path / "other.mcap", lambda t, d: d, metadata=other_cpu)
    code, report, err = _replay_cli(capsys, str(other))
    assert code == 0 and report["comparison"] == "tolerance" and report["tolerance"] == TOLERANCE, report
    assert report["commands_match"] and report["environment_differences"] == [
        f"numpy_simd: X86_V2 X86_V3 -> {read_recording(path).environment['numpy_simd']}"]
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "another numeric environment (numpy_simd" in lines[0], err
    assert "within 1e-09" in lines[0]
    code, report, _ = _replay_cli(capsys, str(other), "--comparison", "bitwise")
    assert code == 0 and report["comparison"] == "bitwise" and report["max_abs_diff"] == 0.0


@pytest.mark.numerics
def test_replay_within_tolerance_still_catches_a_change():
    """The tolerance is no licence: the committed run replayed with the gain changed by one part in a
    million differs by far more than it, and fails."""
    from dataclasses import replace

    from vservo.daemon.app.replay import TOLERANCE, recorded_config, replay

    rec = read_recording(FIXTURES / "sim_ibvs_jpeg.mcap")
    config = recorded_config(rec)
    changed = replace(config, law=replace(config.law, gain=config.law.gain * (1 + 1e-6)))
    report = replay(rec, changed, comparison="tolerance")
    assert not report.commands_match and report.max_abs_diff > 100 * TOLERANCE, report


def test_non_finite_numbers_round_trip_and_the_json_stays_strict(tmp_path):
    """NaN and ±inf (a lost tag, an unbounded diagnostic) survive, and no message holds a NaN literal
    that the Foxglove app would reject."""
    from mcap.reader import make_reader

    path = tmp_path / "nan.mcap"
    V = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e-300])
    law = LawOutput(V.copy(), float("nan"), {"cond": float("inf"), "scale": 0.5})
    state = RobotState(np.full(6, np.nan), np.zeros(6), np.eye(4), V.copy(), float("nan"), 3.0)
    with Recorder(path) as rec:
        rec.write(ch.TWIST_RAW, 1.0, V)
        rec.write(ch.LAW, 1.0, law)
        rec.write(ch.ROBOT_STATE, 1.0, state)
    back = read_recording(path)
    for a in (back.first(ch.TWIST_RAW), back.first(ch.LAW).V_C, back.first(ch.ROBOT_STATE).V_B):
        assert a.tobytes() == V.tobytes() or (np.array_equal(a, V, equal_nan=True)
                                              and np.signbit(a[4]) == np.signbit(V[4]))
    assert np.isnan(back.first(ch.LAW).error_px) and back.first(ch.LAW).diagnostics == {"cond": np.inf,
                                                                                          "scale": 0.5}
    assert np.isnan(back.first(ch.ROBOT_STATE).timestamp) and np.all(np.isnan(back.first(ch.ROBOT_STATE).q))

    def strict(text: str) -> None:
        raise AssertionError(f"non-standard JSON constant {text}")

    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                json.loads(message.data, parse_constant=strict)


def _early_end(proc: subprocess.Popen, log_path: Path) -> str:
    """Why a run ended by itself: its stop reason (the --json summary), else its last log lines."""
    out = proc.stdout.read() if proc.stdout else ""
    try:
        summary = json.loads(out.strip().splitlines()[-1])
        return f"stop reason {summary['stop_reason']!r} after {summary['iterations']} iterations"
    except (IndexError, ValueError, KeyError):
        tail = log_path.read_text(errors="replace").strip().splitlines()[-5:]
        return f"exit {proc.returncode}, no summary; last log lines: " + " | ".join(tail)


@pytest.mark.sim
def test_kill_9_of_vservo_run_leaves_a_replayable_recording(tmp_path):
    """The daemon itself, killed with SIGKILL mid-run (with its emulator: one process group), leaves a
    recording that `vservo replay --salvage` replays up to its last chunk with matching commands."""
    import signal
    import time

    path = tmp_path / "killed.mcap"
    log_path = tmp_path / "run.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "vservo", "run", "--config", str(REPO / "config" / "sim.yaml"), "--json",
             "--record", str(path), "--set", "robot.host=127.0.0.54", "--set", "camera.width=320",
             "--set", "camera.height=240", "--set", "record.image_encoding=raw"],
            cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE, stderr=log,
            text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        # a few chunks on disk: the recorder flushes at least every 0.5 s
        while not (path.exists() and path.stat().st_size > 150_000) and time.monotonic() < deadline:
            if proc.poll() is not None:
                pytest.fail(f"vservo run ended before it could be killed: {_early_end(proc, log_path)}")
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert path.stat().st_size > 150_000
    from vservo.daemon.cli import main

    assert main(["replay", str(path)]) == 2  # truncated: refused without --salvage
    result = subprocess.run([sys.executable, "-m", "vservo", "replay", str(path), "--salvage", "--json"],
                            cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True,
                            text=True, timeout=60)
    report = json.loads(result.stdout)
    assert result.returncode == 0 and report["commands_match"] and not report["complete"]
    assert report["commands"] >= 3


# --- issue 9 items 6, 7: malformed replays and decompression bombs end in one line, exit 2 --------------

FIXTURE = REPO / "tests" / "fixtures" / "sim_ibvs_raw.mcap"


def rewrite(src: Path, dst: Path, edit, metadata=lambda name, m: m, image=None) -> Path:
    """A copy of an MCAP file, message by message in file order, with `edit(topic, dict)` applied to
    every JSON message (it returns the dict to write), `metadata(name, dict)` to every metadata record
    and `image(k, message)` to the k-th image message on /camera/image (a decoded foxglove protobuf
    message, changed in place; it may return bytes to write instead)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer
    from mcap_protobuf.decoder import DecoderFactory

    decoders, k = DecoderFactory(), 0
    with src.open("rb") as f, dst.open("wb") as g:
        reader, writer = make_reader(f), Writer(g)
        writer.start(profile="vservo")
        for m in reader.iter_metadata():
            writer.add_metadata(m.name, metadata(m.name, dict(m.metadata)))
        schemas, channels = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas.get(channel.schema_id, 0))
            data = message.data
            if channel.message_encoding == "json":
                data = json.dumps(edit(channel.topic, json.loads(data))).encode()
            elif channel.topic == ch.FRAME and image is not None:
                msg = decoders.decoder_for(channel.message_encoding, schema)(data)
                changed = image(k, msg)
                data, k = changed if isinstance(changed, bytes) else msg.SerializeToString(), k + 1
            writer.add_message(channels[channel.id], message.log_time, data, message.publish_time)
        writer.finish()
    return dst


def _first(topic: str, change):
    """An edit applying `change(dict)` to the first message on `topic`."""
    done = []

    def edit(t, d):
        if t == topic and not done:
            done.append(True)
            change(d)
        return d

    return edit


@pytest.mark.sim
@pytest.mark.numerics
def test_unedited_rewrite_still_replays_bit_identically(fresh_run, tmp_path, capsys):
    """The rewrite the malformed-replay tests edit changes nothing by itself: a copy of a run recorded
    here replays bit for bit."""
    copy = rewrite(fresh_run[0], tmp_path / "copy.mcap", lambda t, d: d)
    code, report, _ = _replay_cli(capsys, str(copy))
    assert code == 0 and report["comparison"] == "bitwise" and report["commands_match"] is True, report


@pytest.mark.parametrize(
    ("topic", "change", "message"),
    [
        (ch.ROBOT_STATE, lambda d: d.pop("q"), "malformed message on /robot/state"),
        (ch.ROBOT_STATE, lambda d: d.update(q="abc"), "malformed message on /robot/state"),
        (ch.ROBOT_STATE, lambda d: d.update(q=[1, 2, 3]), "q: expected 6 numbers, got shape 3"),
        (ch.ROBOT_STATE, lambda d: d.update(X_BE={"a": 1}), "malformed message on /robot/state"),
        (ch.ROBOT_STATE, lambda d: d["q"].__setitem__(2, None), "robot state q: not finite"),
        (ch.FRAME + ch.META, lambda d: d["camera"].update(fx=0), "camera.fx: must be a positive number"),
        (ch.FRAME + ch.META, lambda d: d["camera"].pop("cy"), "field 'cy' is missing"),
        (ch.FRAME + ch.META, lambda d: d.update(seq="first"), "malformed message on /camera/image/meta"),
        (ch.FRAME + ch.META, lambda d: d.update(camera=[1, 2]), "malformed message on /camera/image/meta"),
        (ch.DETECTIONS, lambda d: d.update(tags=[{"tag_id": 0, "corners": [[1, 2]]}]),
         "tags[0].corners: expected 4x2 numbers"),
        (ch.DETECTIONS, lambda d: d.pop("frame_seq"), "field 'frame_seq' is missing"),
        (ch.TWIST_CMD, lambda d: d.update(V=[1, "x"]), "malformed message on /vservo/twist_cmd"),
        (ch.TICK, lambda d: d.update(now="soon"), "/vservo/tick: frame_seq must be an integer and now"),
        (ch.CONFIG, lambda d: d["law"].update(gain="fast"), "law.gain: expected a number"),
        (ch.CONFIG, lambda d: d["loop"].update(converge_frames=10**400),
         "loop.converge_frames: out of range (401 digits"),
    ],
)
def test_malformed_replays_are_one_line_and_exit_2(tmp_path, capsys, topic, change, message):
    from vservo.daemon.cli import main

    bad = rewrite(FIXTURE, tmp_path / "bad.mcap", _first(topic, change))
    assert main(["replay", str(bad), "--json"]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"vservo: error: {bad}"), captured.err
    assert message in lines[0] and "internal error" not in lines[0], lines[0]
    assert captured.out == ""


def test_a_nan_joint_angle_in_the_cli_is_one_line_and_exit_2(tmp_path):
    nan_q = _first(ch.ROBOT_STATE, lambda d: d["q"].__setitem__(0, None))  # NaN is written as null
    bad = rewrite(FIXTURE, tmp_path / "nan.mcap", nan_q)
    proc = subprocess.run([sys.executable, "-m", "vservo", "replay", str(bad)], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "tick 0 (frame" in lines[0] and "robot state q: not finite" in lines[0]


def _chunk_bomb(path: Path, expanded: int, declared: int) -> Path:
    """A small MCAP file with one zstd chunk of zeros that expands to `expanded` bytes and declares
    `declared`."""
    import zstandard
    from mcap.data_stream import RecordBuilder
    from mcap.records import Chunk, DataEnd, Footer, Header

    z = zstandard.ZstdCompressor(level=3).compressobj()
    block = bytes(1 << 20)
    data = b"".join(z.compress(block) for _ in range(expanded >> 20)) + z.flush()
    out = RecordBuilder()
    out.write(b"\x89MCAP0\r\n")
    for record in (Header(profile="vservo", library="test"),
                   Chunk(compression="zstd", data=data, message_end_time=0, message_start_time=0,
                         uncompressed_crc=0, uncompressed_size=declared),
                   DataEnd(data_section_crc=0),
                   Footer(summary_start=0, summary_offset_start=0, summary_crc=0)):
        record.write(out)
    out.write(b"\x89MCAP0\r\n")
    path.write_bytes(out.end())
    return path


@pytest.mark.parametrize(("expanded", "declared", "message"), [
    (300 << 20, 300 << 20, "a chunk declares 314572800 bytes uncompressed (at most 268435456 are read)"),
    (300 << 20, 1 << 20, "a chunk decompresses to more bytes, not the 1048576 it declares"),
])
def test_a_decompression_bomb_is_refused_without_expanding_it(tmp_path, expanded, declared, message):
    bomb = _chunk_bomb(tmp_path / "bomb.mcap", expanded, declared)
    assert bomb.stat().st_size < 64 * 1024
    code = ("import resource, sys\nfrom vservo.drivers.recording import read_recording\n"
            "try:\n    read_recording(sys.argv[1])\nexcept Exception as exc:\n    print(exc)\n"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n")

    def read(path: Path) -> list[str]:
        proc = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True,
                              timeout=120)
        return proc.stdout.strip().splitlines()

    baseline_kb = int(read(FIXTURE)[-1])  # the same imports, a real 300 KB recording
    error, maxrss_kb = read(bomb)
    assert message in error and "truncated or corrupt recording" in error
    assert int(maxrss_kb) - baseline_kb < 100 * 1024, (maxrss_kb, baseline_kb)  # never held 300 MB


def _shared_bomb(levels: int = 10) -> list:
    """What a YAML alias bomb becomes in memory: 10 references to one list, nested `levels` deep (10^levels
    values once written out)."""
    a: list = ["lol"] * 10
    for _ in range(levels - 1):
        a = [a] * 10
    return a


def test_expanded_items_counts_every_reference_like_the_json_written():
    from vservo.drivers.recording import codec

    small = {"p": _shared_bomb(3), "q": np.zeros((4, 2)), "r": (1.0, None)}

    def written(v):  # an independent count: walk the JSON actually produced
        if isinstance(v, dict):
            return 1 + sum(written(x) for x in v.values())
        if isinstance(v, list):
            return 1 + sum(written(x) for x in v)
        return 1

    plain = json.loads(codec.dumps(small))
    assert codec.expanded_items(small) == written(plain)
    assert codec.expanded_items(_shared_bomb(12), limit=1000) > 1000


def test_recorder_refuses_a_message_that_expands_too_far(tmp_path):
    path = tmp_path / "bomb.mcap"
    with Recorder(path) as rec, pytest.raises(InputError, match="more than 1000000 values"):
        rec.write(ch.CONFIG, 0.0, {"law": {"params": {"notes": _shared_bomb()}}})
    assert read_recording(path).entries == []


def test_no_recording_is_created_for_a_config_the_cell_refuses(tmp_path):
    cell = tmp_path / "cell.yaml"
    cell.write_text("limits:\n  workspace_min_m: [0.5, 0, 0]\n  workspace_max_m: [0, 1, 1]\n")
    run = tmp_path / "run.mcap"
    proc = subprocess.run([sys.executable, "-m", "vservo", "run", "--config", str(cell),
                           "--record", str(run)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "limits.workspace_min_m: must be below workspace_max_m" in lines[0], \
        proc.stderr
    assert not run.exists()


# --- issue 22 items 4, 5: an image message that is garbage, or not the recorded camera's size ---------

JPEG_FIXTURE = REPO / "tests" / "fixtures" / "sim_ibvs_jpeg.mcap"


def rewrite_images(src: Path, dst: Path, image) -> Path:
    """A copy of an MCAP file with `image(k, message)` applied to its k-th frame image (see rewrite)."""
    return rewrite(src, dst, lambda topic, d: d, image=image)


def _encoded(ext: str, width: int, height: int, *params: int) -> bytes:
    ok, buf = cv2.imencode(ext, np.zeros((height, width), np.uint8), list(params))
    assert ok
    return buf.tobytes()


@pytest.mark.parametrize(("ext", "params"), [(".png", ()), (".jpg", ()),
                                             (".jpg", (cv2.IMWRITE_JPEG_PROGRESSIVE, 1))])
@pytest.mark.parametrize(("width", "height"), [(1, 1), (320, 240), (4095, 17), (8000, 8000)])
def test_the_header_gives_the_size_opencv_decodes(ext, params, width, height):
    from vservo.drivers.recording.images import encoded_size

    data = _encoded(ext, width, height, *params)
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert encoded_size(data)[1:] == (decoded.shape[1], decoded.shape[0]) == (width, height)


@pytest.mark.parametrize("command", ["replay", "plot"])
def test_a_garbage_protobuf_image_is_one_line_and_exit_2(tmp_path, capsys, command):
    from vservo.daemon.cli import main

    garbage = b"\xff\xff\xff\xff"  # valid CRCs (the file is written anew), no protobuf message
    bad = rewrite_images(FIXTURE, tmp_path / "bad.mcap", lambda k, msg: garbage if k == 3 else None)
    args = [command, str(bad)] + (["--out", str(tmp_path / "plots")] if command == "plot" else [])
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"vservo: error: {bad}: malformed message on /camera/image at "), err
    assert not (tmp_path / "plots").exists()


OVERSIZE = {  # how the k-th frame is made 8000x8000, and what the one line says
    "PNG": (JPEG_FIXTURE, lambda msg: setattr(msg, "data", _encoded(".png", 8000, 8000)), "PNG header"),
    "JPEG": (JPEG_FIXTURE, lambda msg: setattr(msg, "data", _encoded(".jpg", 8000, 8000)), "JPEG header"),
    "RawImage": (FIXTURE, lambda msg: (setattr(msg, "width", 8000), setattr(msg, "height", 8000)),
                 "RawImage header"),
}


@pytest.mark.parametrize("kind", list(OVERSIZE))
def test_a_frame_not_of_the_recorded_cameras_size_is_refused_before_decoding(tmp_path, capsys, monkeypatch,
                                                                             kind):
    from vservo.daemon.cli import main
    from vservo.drivers.recording import images

    src, change, header = OVERSIZE[kind]
    bad = rewrite_images(src, tmp_path / "big.mcap", lambda k, msg: change(msg) if k >= 2 else None)
    decoded = []
    real_imdecode = images.cv2.imdecode
    monkeypatch.setattr(images.cv2, "imdecode", lambda buf, flags: decoded.append(len(buf)) or
                        real_imdecode(buf, flags))
    assert main(["replay", str(bad), "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert f"image: 8000x8000 px ({header}), not the recorded camera's 320x240: not decoded" in err[0]
    assert len(decoded) == (2 if kind != "RawImage" else 0)  # the two good frames before it only


def test_a_frame_of_neither_png_nor_jpeg_is_refused(tmp_path, capsys):
    from vservo.daemon.cli import main

    bmp = _encoded(".bmp", 320, 240)
    bad = rewrite_images(JPEG_FIXTURE, tmp_path / "bmp.mcap", lambda k, msg: setattr(msg, "data", bmp))
    assert main(["replay", str(bad)]) == 2
    assert "image: neither PNG nor JPEG" in capsys.readouterr().err


def test_a_frame_camera_other_than_the_recorded_configs_is_refused(tmp_path, capsys):
    from vservo.daemon.cli import main

    def bigger(d):
        d["camera"].update(width=8000, height=8000)

    bad = rewrite(FIXTURE, tmp_path / "meta.mcap", _first(ch.FRAME + ch.META, bigger))
    assert main(["replay", str(bad)]) == 2
    assert "camera.width: 8000, not the recorded config's camera.width 320" in capsys.readouterr().err


@pytest.mark.parametrize(("out", "message"), [
    ("a-file", "--out {out}: is a file, not a folder"),
    ("/proc/vservo-plots", "--out {out}: cannot make the folder (No such file or directory)"),
    ("a-file/sub", "--out {out}: cannot make the folder (Not a directory)"),
    ("taken", "--out {out}: cannot write feature_paths.png (Is a directory)"),
])
def test_plot_into_a_place_it_cannot_write_is_one_line_and_exit_2(tmp_path, capsys, out, message):
    from vservo.daemon.cli import main

    (tmp_path / "a-file").write_text("not a folder")
    (tmp_path / "taken" / "feature_paths.png").mkdir(parents=True)  # where the first plot goes
    out = out if out.startswith("/") else str(tmp_path / out)
    assert main(["plot", str(FIXTURE), "--out", out]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"vservo: error: {message.format(out=out)}"]
