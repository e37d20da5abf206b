"""`vservo check`: the preflight an integrator runs first. Each check gives one `Check` (ok, warn or
fail, what was found, and a fix). Nothing here moves the arm or uploads a program: the robot is probed,
asked over the dashboard and read through an RTDE receive interface only. Every network step has a
timeout of at most ROBOT_TIMEOUT_S, so an unreachable robot is reported within seconds."""

from __future__ import annotations

import contextlib
import ctypes.util
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from vservo.daemon.api.auth import GUESSABLE_BITS, estimated_bits, read_token
from vservo.daemon.app.cell import Cell, make_tag_detector, target_board
from vservo.daemon.config import CameraConfig, Config, load_config
from vservo.servo.errors import MissingExtraError, VservoError
from vservo.servo.kinematics import get_model
from vservo.servo.se3 import inv, matrix_to_ur_pose, ur_pose_to_matrix
from vservo.sim_backends import EGL_FIX

ROBOT_TIMEOUT_S = 2.0
RATE_FRAMES = 15  # frames timed for the rate check
EXTRAS_CHECK = "extras"  # a package of an extra the cell needs is missing: a bad install, not hardware
RATE_OK, RATE_WARN = 0.9, 0.6  # fraction of camera.rate_hz measured: ok above, warn above, fail below


@dataclass(frozen=True)
class Check:
    name: str
    status: str  # "ok", "warn", "fail"
    detail: str
    fix: str = ""

    def line(self) -> str:
        return f"{self.status:<4} {self.name}: {self.detail}" + (f" (fix: {self.fix})" if self.fix else "")

    def to_json(self) -> dict:
        return asdict(self)


def _guard(name: str, fix: str, fn: Callable[[], list[Check]]) -> list[Check]:
    try:
        return fn()
    except MissingExtraError as exc:
        return [_missing_extra(exc)]
    except VservoError as exc:
        return [Check(name, "fail", exc.message, fix)]


def _missing_extra(exc: MissingExtraError) -> Check:
    return Check(EXTRAS_CHECK, "fail", exc.need, exc.fix)


# ------------------------------------------------------------------ robot
def check_robot(config: Config) -> list[Check]:
    from vservo.drivers.robot_link.dashboard import Dashboard
    from vservo.drivers.ur_identity import identify
    from vservo.drivers.ur_robot import probe_rtde

    rc = config.robot
    timeout = min(rc.connect_timeout_s, ROBOT_TIMEOUT_S)
    probe_rtde(rc.host, timeout)
    out = [Check("robot", "ok", f"controller at {rc.host} answers on RTDE, dashboard and script ports")]
    ident = identify(rc.host, timeout)
    out.append(_remote_control(Dashboard(rc.host, timeout=timeout), ident.version[0]))
    if ident.model is None:
        out.append(Check("robot.model", "warn", f"the controller cannot tell its model ({ident.describe()})",
                         f"make sure the arm is a {rc.model}"))
    elif ident.model != rc.model:
        out.append(Check("robot.model", "fail", f"the controller is {ident.describe()}, robot.model is "
                         f"{rc.model}", f"set robot.model: {ident.model}"))
    else:
        out.append(Check("robot.model", "ok", f"{ident.describe()}; generation {ident.generation}"))
    out += _tcp_offset(config, ident.model == rc.model)
    return out


def _remote_control(dashboard, major: int) -> Check:
    """e-Series: the dashboard's `is in remote control`; CB3 has no such mode, PolyScope X no dashboard."""
    if major >= 10:
        return Check("robot.remote_control", "warn", f"controller major {major} has no dashboard to ask",
                     "check Remote Control on the pendant")
    reply = dashboard.command("is in remote control").lower()
    if "true" in reply:
        return Check("robot.remote_control", "ok", "on")
    if "false" in reply:
        return Check("robot.remote_control", "fail", "off", "switch the pendant to Remote Control")
    return Check("robot.remote_control", "warn" if major <= 3 else "fail", f"dashboard says {reply!r}",
                 "" if major <= 3 else "switch the pendant to Remote Control")


def _tcp_offset(config: Config, model_known: bool) -> list[Check]:
    """The controller's TCP offset from its own report: X_EP = X_BE(q)⁻¹ · X_BP(actual TCP); and its
    current joints against the collision model."""
    import rtde_receive

    from vservo.drivers.ur_robot import client_output_to_log

    if not model_known:
        return [Check("robot.tcp_offset", "warn", "not read: the arm's model is not confirmed", "")]
    rc = config.robot
    try:
        with client_output_to_log():
            rx = rtde_receive.RTDEReceiveInterface(rc.host, rc.frequency_hz)
            q, X_BP = np.asarray(rx.getActualQ()), ur_pose_to_matrix(rx.getActualTCPPose())
            rx.disconnect()
    except RuntimeError as exc:
        return [Check("robot.tcp_offset", "fail", f"RTDE receive: {exc}", "check the RTDE interface")]
    pose = matrix_to_ur_pose(inv(get_model(rc.model).flange(q)) @ X_BP)
    values = ", ".join(f"{v:.4f}" for v in pose)
    return [Check("robot.tcp_offset", "ok", f"[{values}] (x y z m, rx ry rz rad); the filter uses it"),
            check_clearance(config, q, "the arm's current joints", "collision.joints")]


# ------------------------------------------------------------------ camera, tag
def check_camera(config: Config, cell: Cell) -> list[Check]:
    cc = config.camera
    camera = cell.open_camera()
    frames = [camera.read(cc.frame_timeout_s + 5.0)]  # the first frame may be slow (pipeline start)
    t0 = time.monotonic()
    frames += [camera.read(cc.frame_timeout_s) for _ in range(RATE_FRAMES)]
    rate = RATE_FRAMES / max(time.monotonic() - t0, 1e-9)
    cam = frames[-1].camera
    intr = f"fx {cam.fx:.1f} fy {cam.fy:.1f} cx {cam.cx:.1f} cy {cam.cy:.1f} px, {cam.width}x{cam.height}"
    status = "ok" if rate >= RATE_OK * cc.rate_hz else "warn" if rate >= RATE_WARN * cc.rate_hz else "fail"
    if status == "fail" and cc.driver == "sim":
        status = "warn"  # rendered on this CPU: a slow machine, not a broken camera
    out = [Check("camera", status, f"{cc.driver} delivers {rate:.1f} Hz (configured {cc.rate_hz:g} Hz); "
                 f"intrinsics in use: {intr}",
                 "" if status == "ok" else "lower camera.rate_hz, or free the USB bus or the CPU")]
    if (cam.width, cam.height) != (cc.width, cc.height):
        out.append(Check("camera.size", "fail", f"frames are {cam.width}x{cam.height}, camera.width/height "
                         f"say {cc.width}x{cc.height}", "set camera.width and camera.height to the frames"))
    detector = make_tag_detector(config)
    board = target_board(config)
    ids = [config.target.tag_id] if board is None else board.ids
    seen = sum(any(d.find(i) is not None for i in ids) for d in map(detector.detect, frames[-5:]))
    tag = f"tag {config.target.tag_id}" if board is None else f"a marker of the board ({len(ids)} markers)"
    out.append(Check("tag", "ok", f"{tag} seen in {seen} of the last 5 frames") if seen else
               Check("tag", "fail", f"{tag} not seen in the last 5 frames",
                     "put the tag in view, check target.tag_id (or target.board) and the lighting"))
    return out


def check_calibration(config: Config) -> Check:
    from vservo.calib.calibration_file import load

    cc = config.camera
    if cc.calibration_file is None:
        if cc.driver == "sim":
            return Check("calibration", "ok", "none needed: the sim camera's intrinsics come from "
                         "sim.fovy_deg")
        return Check("calibration", "warn", "no camera.calibration_file: intrinsics from the driver, X_EC "
                     "from camera.camera_in_flange", "run vservo calib and set camera.calibration_file")
    cal = load(cc.calibration_file)
    if cal.camera is None:
        return Check("calibration", "fail", f"{cc.calibration_file} has no intrinsics",
                     "run vservo calib intrinsics")
    size = f"{cal.camera.width}x{cal.camera.height}"
    if (cal.camera.width, cal.camera.height) != (cc.width, cc.height):
        return Check("calibration", "fail", f"{cc.calibration_file} is for {size}, the camera is set to "
                     f"{cc.width}x{cc.height}", "recalibrate at this resolution")
    serial = cal.intrinsics.get("camera_serial")
    if serial and cc.device and str(serial) != cc.device:
        return Check("calibration", "fail", f"{cc.calibration_file} was made for camera {serial}, "
                     f"camera.device is {cc.device}", "recalibrate this camera or fix camera.device")
    if cc.mount == "hand" and cal.X_EC is None and cc.camera_in_flange == CameraConfig().camera_in_flange:
        return Check("calibration", "warn", f"{cc.calibration_file} ({size}) has no hand-eye transform: "
                     "X_EC is the default camera.camera_in_flange",
                     "run vservo calib handeye or set camera.camera_in_flange")
    return Check("calibration", "ok", f"{cc.calibration_file} ({size})")


def check_goal(config: Config) -> Check:
    """A simulated cell's goal is one the arm can hold: the flange pose X_BE = X_BT · X_TD · X_EC⁻¹ (a
    fixed camera's: X_BM* · X_EM⁻¹, daemon/app/cell.py sim_desired_marker_in_base) has a
    joint solution (IK from the start pose) inside the joint limits less their margin, with the TCP
    inside the workspace box and the Jacobian below the singularity stop (servo/safety/filter.py)."""
    from vservo.daemon.app.cell import X_EC_of, emulated_model, make_limits, sim_initial_q

    assert config.sim is not None
    model = emulated_model(config)
    arm = get_model(model)
    X_BE = config.sim.target_in_base.matrix() @ config.goal.camera_in_target.matrix() @ inv(X_EC_of(config))
    fix = "move the target (sim.target_in_base) or the goal (goal.camera_in_target) within the arm's reach"
    if config.camera.mount == "fixed":  # the flange where the run puts the tool's marker
        from vservo.daemon.app.cell import sim_desired_marker_in_base
        from vservo.daemon.mount_config import sim_fixed_poses

        X_BE = sim_desired_marker_in_base(config, config.sim) @ inv(sim_fixed_poses(config)[1])
        fix = ("move the goal (goal.marker_in_camera, marker_in_base or tool_in_part) or the part "
               "(sim.target_in_base) within the arm's reach")
    seeds = [np.deg2rad(config.sim.home_q_deg)]
    with contextlib.suppress(VservoError):  # a start out of reach: the home pose seeds alone
        seeds.insert(0, sim_initial_q(config, config.sim))
    q = next((q for q in (arm.ik(X_BE, seed) for seed in seeds) if q is not None), None)
    where = ", ".join(f"{v:.3f}" for v in X_BE[:3, 3])
    if q is None:
        distance = float(np.linalg.norm(X_BE[:3, 3]))
        return Check("goal", "fail", f"the goal puts the flange at [{where}] m, {distance:.3f} m from the "
                     f"base origin: no joint solution for {model} (reach about {arm.reach_m:.2f} m)", fix)
    tcp = arm.with_tcp(config.sim.emulator.tcp_offset.matrix())
    limits = make_limits(config, tcp)
    outside = [j for j in range(6) if not limits.q_lo_margin[j] <= q[j] <= limits.q_hi_margin[j]]
    if outside:
        j = outside[0]
        return Check("goal", "fail", f"the goal needs joint {j + 1} at {np.degrees(q[j]):.1f}°, outside "
                     f"[{np.degrees(limits.q_lo_margin[j]):.1f}°, {np.degrees(limits.q_hi_margin[j]):.1f}°] "
                     "(its limits less limits.joint_margin_deg)", fix)
    p = tcp.fk(q)[:3, 3]
    if np.any(p < limits.lower_box) or np.any(p > limits.upper_box):
        return Check("goal", "fail", f"the goal puts the TCP at [{', '.join(f'{v:.3f}' for v in p)}] m, "
                     "outside the workspace box (limits.workspace_min_m/max_m)", fix)
    cond = tcp.manipulability_condition(q)
    angles = ", ".join(f"{v:.1f}" for v in np.degrees(q))
    if cond >= limits.singularity_stop:
        return Check("goal", "fail", f"the goal's joint solution [{angles}]° is singular (cond {cond:.0f} >= "
                     f"limits.singularity_stop {limits.singularity_stop:g}): the filter stops before it", fix)
    if cond >= limits.singularity_slow:
        return Check("goal", "warn", f"the goal's joint solution [{angles}]° is near a singularity (cond "
                     f"{cond:.0f}): the filter slows down there", fix)
    return Check("goal", "ok", f"reachable by {model} at [{angles}]° (cond {cond:.1f})")


def check_clearance(config: Config, q: np.ndarray, what: str, name: str, model_name: str | None = None,
                    ) -> Check:
    """`what` (the simulated start, the arm's current joints) against the collision model: fails when a
    pair is already inside limits.clearance_m, where the filter would stop any motion that closes it."""
    from vservo.servo.collision.model import collision_model

    model = collision_model(model_name or config.robot.model, config.cell, config.limits.clearance_m)
    D = model.distances(np.asarray(q, dtype=float))
    c_mm = config.limits.clearance_m * 1e3
    if not D.d.size:
        return Check(name, "ok", f"{what}: no pair to check")
    k = D.nearest()
    if D.d[k] < config.limits.clearance_m:
        return Check(name, "fail", f"{what}: {D.describe(k)}, inside limits.clearance_m {c_mm:g} mm: the "
                     "filter stops every motion that closes it",
                     "move the arm clear, or correct the cell's obstacles (vservo config show lists them)")
    return Check(name, "ok", f"{what}: nearest {D.describe(k)} (clearance {c_mm:g} mm, "
                 f"{len(model.pairs)} pairs)")


def check_start(config: Config) -> Check:
    """The simulated cell's start pose (sim.start_offset from the goal) clear of the cell and itself."""
    from vservo.daemon.app.cell import emulated_model, sim_initial_q

    assert config.sim is not None
    return check_clearance(config, sim_initial_q(config, config.sim), "the start pose", "collision.start",
                           emulated_model(config))


def check_egl() -> Check:
    backend = os.environ.get("MUJOCO_GL") or "egl"
    try:
        import vservo.sim_backends.ur5e_mjcf  # noqa: F401  (loads MuJoCo's GL backend)
    except MissingExtraError as exc:
        return _missing_extra(exc)
    except VservoError as exc:
        return Check("sim.egl", "fail", exc.message, EGL_FIX)
    if backend == "egl" and ctypes.util.find_library("EGL") is None:
        return Check("sim.egl", "fail", "libEGL not found", EGL_FIX)
    return Check("sim.egl", "ok", f"MuJoCo renders with MUJOCO_GL={os.environ.get('MUJOCO_GL', backend)}")


def check_token(path: str) -> Check:
    """The service's token file as `vservo serve` reads it (mode, encoding, length, characters), and a
    warning for a guessable token."""
    make = "head -c 32 /dev/urandom | base64 > FILE; chmod 600 FILE (or use LoadCredential=)"
    try:
        token = read_token(path)
    except VservoError as exc:
        return Check("api_token", "fail", exc.message, make)
    bits = estimated_bits(token)
    if bits < GUESSABLE_BITS:
        return Check("api_token", "warn", f"{path}: the token is guessable (about {bits:.0f} bits from "
                     f"{len(token)} characters, {len(set(token))} distinct)", make)
    return Check("api_token", "ok", f"{path}: mode 0600, {len(token)} characters, about {bits:.0f} bits")


# ------------------------------------------------------------------ all of them
def run_checks(config_path: str, overrides: list[str], token_file: str | None = None) -> list[Check]:
    try:
        config = load_config(config_path, overrides)
    except VservoError as exc:
        return [Check("config", "fail", exc.message, "fix the key named")]
    checks = [Check("config", "ok", f"{config.source} is valid (robot.model {config.robot.model})")]
    if token_file is not None:
        checks.append(check_token(token_file))
    checks += _guard("calibration", "fix camera.calibration_file", lambda: [check_calibration(config)])
    if config.camera.driver == "sim":
        checks.append(check_egl())
    if config.sim is not None:
        checks += _guard("goal", "fix sim.target_in_base or goal.camera_in_target",
                         lambda: [check_goal(config)])
        checks += _guard("collision.start", "fix sim.start_offset or the cell's obstacles",
                         lambda: [check_start(config)])
    cell = Cell(config)  # only its emulator and camera are opened: the robot is not connected
    try:
        if config.sim is not None and config.sim.emulator.start:
            checks += _guard("sim.emulator", "free the emulator's ports on robot.host",
                             lambda: _start_emulator(cell, config))
        checks += _guard("robot", f"check robot.host ({config.robot.host}), the network and that the "
                         "controller is on", lambda: check_robot(config))
        if any(c.name == EXTRAS_CHECK for c in checks):
            checks.append(Check("camera", "warn", "not checked: its extra is missing", "install it (above)"))
        elif config.camera.driver == "sim" and any(c.name == "robot" and c.status == "fail" for c in checks):
            checks.append(Check("camera", "fail", "not checked: the sim camera renders the emulator's joints",
                                "start the emulator (sim.emulator.start: true) or fix robot.host"))
        else:
            checks += _guard("camera", "check camera.driver, camera.device and the cable",
                             lambda: check_camera(config, cell))
    finally:
        cell.__exit__(None, None, None)
    return checks


def _start_emulator(cell: Cell, config: Config) -> list[Check]:
    assert config.sim is not None
    cell.start_emulator(config.sim)
    return [Check("sim.emulator", "ok", f"emulated {config.robot.model} started on {config.robot.host}")]
