"""`vservo calib capture | intrinsics | handeye`: CMM-style calibration (calib/)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

import numpy as np

from vservo.daemon.overrides import add_set_argument
from vservo.servo.errors import InputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calib", help="calibrate the camera (intrinsics) and the hand-eye transform",
                       description="CMM-style calibration: the arm carries the camera through a 3-D grid "
                                   "of poses; linear, eigenvalue and nonlinear intrinsics; hand-eye.")
    calib_sub = p.add_subparsers(dest="calib_command", metavar="STEP", required=True,
                                 parser_class=_OneLineParser)
    _register_capture(calib_sub)
    _register_intrinsics(calib_sub)
    _register_handeye(calib_sub)


# ---------------------------------------------------------------- argument helpers

class _OneLineParser(argparse.ArgumentParser):
    """A bad argument is one line, `vservo: error: calib STEP: …`, and exit 2 (no usage dump)."""

    def error(self, message: str) -> NoReturn:
        step = self.prog.removeprefix("vservo ")
        self.exit(2, f"vservo: error: {step}: {message} (see `vservo {step} --help`)\n")


def _number(low: float, high: float, unit: str = "", low_open: bool = True) -> Callable[[str], float]:
    """An argument type: a finite number in (low, high] (or [low, high]); argparse names the option."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = float("nan")
        if not (low < v <= high if low_open else low <= v <= high):
            raise argparse.ArgumentTypeError(
                f"must be a number {'>' if low_open else '≥'} {low:g} and ≤ {high:g}{unit}, got '{text}'")
        return v

    return parse


SIGMA_PX = _number(0.0, 100.0, " px")
FORMATS = ("vservo", "ros", "opencv")  # calib/calibration_formats.py FORMATS (not imported: it loads cv2)


def _triple(text: str, kind: type = float, high: float = 10_000.0) -> tuple:
    """Three values 'AxBxC' (or 'A,B,C'), each finite in [0, high] ([1, high] for integers)."""
    try:
        v = tuple(kind(x) for x in text.lower().replace("x", ",").split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not three numbers like 3x3x2") from None
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"'{text}' needs three values")
    low = 1 if kind is int else 0.0
    if not all(low <= x <= high for x in v):
        raise argparse.ArgumentTypeError(f"'{text}': each value must be in {low:g}..{high:g}")
    return v


def _pose6(text: str) -> np.ndarray:
    """'x,y,z,rx,ry,rz' in mm and degrees (θu) to a 4x4 pose."""
    from vservo.servo.se3 import pose_from_rotvec

    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not x,y,z,rx,ry,rz (mm, degrees)") from None
    if len(v) != 6:
        raise argparse.ArgumentTypeError("a pose needs x,y,z,rx,ry,rz (mm, degrees)")
    if not (all(abs(x) <= 100_000.0 for x in v[:3]) and all(abs(x) <= 360.0 for x in v[3:])):
        raise argparse.ArgumentTypeError(f"'{text}': a pose within 100 m and 360° (mm, degrees)")
    return pose_from_rotvec(np.array(v[:3]) / 1000.0, np.deg2rad(v[3:]))


def _common_output(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--force", action="store_true", help="replace a calibration file even if it is better")


# ---------------------------------------------------------------- capture

def _register_capture(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("capture", help="move through a grid of poses and record detections",
                       description="Move the camera through a 3-D grid of poses around the target (every "
                                   "pose checked against the safety limits before any motion), settle, "
                                   "capture frames, detect and append to a dataset; rerun to resume.")
    p.add_argument("--config", required=True, help="cell config YAML (e.g. config/sim.yaml)")
    add_set_argument(p)
    p.add_argument("--board", metavar="FILE", help="a board file (as target.board): every marker seen gives "
                   "4 points, and `calib intrinsics --dataset` uses them all (default: the config's target)")
    p.add_argument("--out", required=True, help="dataset directory (created, or resumed when it exists)")
    p.add_argument("--grid", type=lambda s: _triple(s, int, 100), default=(3, 3, 2),
                   help="poses per axis (3x3x2)")
    p.add_argument("--extent-mm", type=_triple, default=(100.0, 100.0, 80.0), help="grid size (100x100x80)")
    p.add_argument("--standoff-mm", type=_number(0.0, 10_000.0, " mm"), default=300.0,
                   help="grid centre above the tag (300)")
    p.add_argument("--roll-deg", type=_number(-180.0, 180.0, "°", low_open=False), default=15.0,
                   help="alternating roll about the optical axis")
    p.add_argument("--frames", type=int, default=3, help="frames averaged per pose (3)")
    p.add_argument("--settle-s", type=_number(0.0, 60.0, " s", low_open=False), default=0.3)
    p.add_argument("--target-in-base", type=_pose6, metavar="X,Y,Z,RX,RY,RZ",
                   help="tag pose in the base (mm, degrees θu); default: sim.target_in_base")
    p.add_argument("--save-images", action="store_true", help="also write every frame as PNG")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run_capture, drives_arm=True)


def run_capture(args: argparse.Namespace) -> int:
    from vservo.calib import dataset as ds
    from vservo.calib.capture import GridSpec, capture, check_plan, plan_poses
    from vservo.daemon.app.calibration import SafeMover
    from vservo.daemon.app.cell import Cell, X_EC_of, make_safety, target_board
    from vservo.daemon.app.gc_policy import no_full_collections
    from vservo.daemon.config import load_config
    from vservo.servo.kinematics import get_model

    board_set = [f"target.board={Path(args.board).resolve()}"] if args.board else []
    config = load_config(args.config, [*args.overrides, *board_set])
    if not 1 <= args.frames <= 1000:
        raise InputError("--frames must be 1..1000")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: not a folder (a dataset is a folder, created or resumed)")
    X_BT = args.target_in_base
    if X_BT is None and config.sim is not None:
        X_BT = config.sim.target_in_base.matrix()
    if X_BT is None:
        raise InputError("give --target-in-base (the tag pose in the robot base, mm and degrees)")
    spec = GridSpec(tuple(args.grid), tuple(v / 1000.0 for v in args.extent_mm), args.standoff_mm / 1000.0,
                    float(np.deg2rad(args.roll_deg)), args.frames, args.settle_s)
    X_EC = X_EC_of(config)
    poses = plan_poses(spec, X_BT, X_EC)
    limits = make_safety(config).limits
    board = target_board(config)  # a board gives 4 points per marker seen instead of 4 per view
    with Cell(config) as cell:
        parts = cell.parts
        camera = parts.camera.camera
        qs = check_plan(poses, parts.robot.state().q, limits, camera, X_EC, X_BT, config.target.tag_size_m,
                        arm=get_model(config.robot.model),
                        points_T=None if board is None else board.corners_T())
        meta = {"grid": spec.to_dict(), "config": str(config.source), "tag_id": config.target.tag_id,
                "X_EC_nominal": X_EC.tolist()}
        data = ds.create(args.out, camera, config.target.tag_size_m, poses, X_BT, meta, board=board)
        mover = SafeMover(parts.robot, parts.channel, make_safety(config), config.robot.accel_m_s2)
        with no_full_collections():  # as a servo run: no full collection between two twists
            result = capture(parts.robot, parts.camera, parts.detector, mover, data, qs, spec, limits,
                             save_images=args.save_images,
                             progress=not args.no_progress and sys.stderr.isatty())
    result["dataset"] = str(Path(args.out))
    if args.json:
        print(json.dumps(result))
    else:
        print(f"vservo calib capture: {result['captured']} of {result['poses']} poses in {result['dataset']} "
              f"({result['this_run']} this run, {result['missed']} without the tag)")
    return 0 if result["captured"] == result["poses"] else 1


# ---------------------------------------------------------------- intrinsics

def _register_intrinsics(sub: argparse._SubParsersAction) -> None:
    from vservo.calib.pipeline import METHODS

    p = sub.add_parser("intrinsics", help="calibrate the camera intrinsics",
                       description="Intrinsics from a lattice of known 3-D points: linear DLT, linear with "
                                   "distortion (eigenvalue problem, no initial guess) or nonlinear with a "
                                   "robust loss, with parameter covariance and quality gates.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--lattice", metavar="FILE.csv", help="CSV with columns X,Y,Z,u,v (metres, pixels)")
    src.add_argument("--dataset", metavar="DIR", help="a `vservo calib capture` dataset")
    p.add_argument("--image-size", metavar="WxH", help="image size (required with --lattice)")
    p.add_argument("--target-in-base", type=_pose6, metavar="X,Y,Z,RX,RY,RZ",
                   help="with --dataset: the tag pose in the base, if the dataset does not hold it")
    p.add_argument("--method", choices=list(METHODS), default="nonlinear")
    p.add_argument("--compare", action="store_true", help="run all three methods and print a comparison")
    p.add_argument("--sigma-px", type=SIGMA_PX, default=0.2,
                   help="detector noise per coordinate assumed by the χ² test (0.2 px)")
    p.add_argument("--out", metavar="FILE", help="write the calibration file the daemon reads (YAML/JSON)")
    p.add_argument("--format", choices=FORMATS, default="vservo",
                   help="--out's format: vservo (with the quality figures; the hand-eye goes in it too), "
                        "ros (ROS camera_info YAML) or opencv (OpenCV FileStorage YAML)")
    p.add_argument("--report", metavar="DIR", help="write residual and uncertainty PNGs and summary.json")
    _common_output(p)
    p.set_defaults(func=run_intrinsics)



def _load_lattice(args: argparse.Namespace):
    from vservo.calib import dataset as ds
    from vservo.calib.lattice import check_lattice, parse_image_size, read_csv

    if args.lattice:
        if not args.image_size:
            raise InputError("--lattice needs --image-size WxH")
        return read_csv(args.lattice, *parse_image_size(args.image_size))
    lattice = ds.load(args.dataset).to_lattice(args.target_in_base)
    check_lattice(lattice, args.dataset)
    return lattice


def _calibrate(method: str, lattice):
    """One method on the lattice; a numerically degenerate lattice is bad input, not a crash."""
    from vservo.calib.pipeline import METHODS

    try:
        return METHODS[method](lattice)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
        raise InputError(f"{method} calibration failed on a degenerate lattice ({exc}); nothing written") \
            from None


def run_intrinsics(args: argparse.Namespace) -> int:
    from vservo.calib.calibration_file import save_intrinsics
    from vservo.calib.pipeline import METHODS, assess, opencv_camera, summary
    from vservo.calib.quality import gate_failures, intrinsics_warnings
    from vservo.calib.report import pyplot, write_report
    from vservo.calib.staged import Staged

    if args.report:
        pyplot()  # without the plots extra: its one-line error before anything is written
    lattice = _load_lattice(args)
    methods = list(METHODS) if args.compare else [args.method]
    results, summaries, objs = {}, {}, {}
    for m in methods:
        results[m] = _calibrate(m, lattice)
        try:
            quality, objs[m] = assess(results[m], lattice, args.sigma_px)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise InputError(f"{m} calibration: its quality cannot be assessed on this lattice ({exc}); "
                             "nothing written") from None
        summaries[m] = summary(results[m], lattice, quality)
        if args.dataset:  # the lattice lives in the flange frame: its camera pose is X_CE
            from vservo.servo.se3 import inv, matrix_to_ur_pose

            summaries[m]["X_EC_from_lattice"] = matrix_to_ur_pose(inv(results[m].X_CW)).tolist()
    chosen = args.method
    failed = gate_failures(results[chosen], summaries[chosen]["quality"])
    notes = []
    if failed:  # print the figures, write nothing, exit 2 saying why
        _print_intrinsics(args, summaries, chosen, [])
        raise InputError(f"{chosen} calibration rejected: {'; '.join(failed)}; nothing written")
    with Staged() as staged:  # the calibration file and the report, or neither
        if args.out:
            cam, _ = opencv_camera(results[chosen])
            s = {k: v for k, v in summaries[chosen].items()
                 if k not in ("fx", "fy", "cx", "cy", "dist", "width", "height")}
            notes.append(save_intrinsics(args.out, cam, s, force=args.force, staged=staged, fmt=args.format))
        if args.report:
            r = results[chosen]
            notes.append("report: " + ", ".join(write_report(args.report, r, lattice.uv, objs[chosen]["umap"],
                                                              objs[chosen]["cv"], summaries[chosen], staged)))
        staged.commit()
    _warn(f"{chosen} calibration accepted", intrinsics_warnings(summaries[chosen]["quality"]))
    _print_intrinsics(args, summaries, chosen, notes)
    return 0


def _warn(what: str, warnings: list[str]) -> None:
    for w in warnings:
        print(f"vservo: warning: {what}: {w}", file=sys.stderr)


def _print_intrinsics(args: argparse.Namespace, summaries: dict, chosen: str, notes: list[str]) -> None:
    from vservo.calib.pipeline import compare_table

    if args.json:
        out = summaries if args.compare else summaries[chosen]
        print(json.dumps(_without_covariance(out) if args.compare else out))
        return
    print(compare_table(summaries) if args.compare else _intrinsics_line(summaries[chosen]))
    for n in notes:
        print(n)


def _without_covariance(summaries: dict) -> dict:
    return {m: {k: v for k, v in s.items() if k != "covariance"} for m, s in summaries.items()}


def _intrinsics_line(s: dict) -> str:
    from vservo.calib.quality import chi2_label

    sd = s["std"]
    q = s["quality"]
    chi = chi2_label(q["chi2"])
    return (f"vservo calib intrinsics ({s['method']}): fx {s['fx']:.2f}±{sd['fx']:.2f}  fy {s['fy']:.2f}±"
            f"{sd['fy']:.2f}  cx {s['cx']:.2f}±{sd['cx']:.2f}  cy {s['cy']:.2f}±{sd['cy']:.2f} px; "
            f"k1 {s['dist'][0]:.4f} k2 {s['dist'][1]:.4f}; RMS {s['rms_px']:.3f} px over {s['n_inliers']}/"
            f"{s['n_points']} points; χ² {chi}; median uncertainty {q['uncertainty']['median_px']:.3f} px")


# ---------------------------------------------------------------- hand-eye

def _register_handeye(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("handeye", help="calibrate the camera pose on the flange (X_EC)",
                       description="Hand-eye X_EC from a capture dataset and known intrinsics: OpenCV's "
                                   "closed forms as seeds, then a refinement that models robot pose errors. "
                                   "Refuses motion sets with too little rotation diversity.")
    p.add_argument("--dataset", required=True, metavar="DIR")
    p.add_argument("--calibration", required=True, metavar="FILE",
                   help="calibration file with the intrinsics; X_EC is written into it (or --out)")
    p.add_argument("--out", metavar="FILE", help="write here instead of --calibration")
    p.add_argument("--tag-id", type=int, help="tag to use (default: every marker of a board dataset, else "
                   "the lowest id seen)")
    p.add_argument("--sigma-px", type=SIGMA_PX, default=0.2, help="corner noise per coordinate (0.2 px)")
    p.add_argument("--robot-sigma-mm", type=_number(0.0, 1000.0, " mm"), default=0.2,
                   help="robot translation error per axis")
    p.add_argument("--robot-sigma-deg", type=_number(0.0, 180.0, "°"), default=0.0115,
                   help="robot rotation error per axis")
    p.add_argument("--min-diversity-deg", type=_number(0.0, 180.0, "°", low_open=False), default=3.0,
                   help="refuse motion sets rotating less than this about a second axis")
    p.add_argument("--trust-robot", action="store_true", help="do not model robot pose errors")
    p.add_argument("--format", choices=FORMATS, default="vservo",
                   help="vservo only: ROS camera_info and OpenCV files have no place for the hand-eye")
    _common_output(p)
    p.set_defaults(func=run_handeye)


def run_handeye(args: argparse.Namespace) -> int:
    from vservo.calib import dataset as ds
    from vservo.calib.calibration_file import load, no_place_for_hand_eye, now_iso, save_hand_eye
    from vservo.calib.calibration_formats import FORMAT_NAMES
    from vservo.calib.handeye import NoiseModel, calibrate_handeye, rotation_diversity_deg
    from vservo.calib.quality import handeye_chi2, handeye_gate_failures, handeye_warnings
    from vservo.servo.se3 import pose_to_rotvec

    if args.format != "vservo":
        raise InputError(f"calib handeye writes the vservo format only: {FORMAT_NAMES[args.format]} files "
                         "have no place for the hand-eye transform (write the intrinsics in one with `calib "
                         f"intrinsics --format {args.format}`)")
    cal = load(args.calibration)
    if cal.camera is None:
        raise InputError(f"{args.calibration} holds no intrinsics: run `vservo calib intrinsics --out` first")
    if args.out is None and cal.kind != "vservo":
        raise InputError(no_place_for_hand_eye(args.calibration, cal.kind))
    data = ds.load(args.dataset).to_handeye(cal.camera, args.tag_id)
    noise = NoiseModel(args.sigma_px, args.robot_sigma_mm / 1000.0, float(np.deg2rad(args.robot_sigma_deg)))
    model_robot = not args.trust_robot
    r = calibrate_handeye(data, noise, model_robot=model_robot, min_diversity_deg=args.min_diversity_deg)
    p, u = pose_to_rotvec(r.X_EC)
    with np.errstate(invalid="ignore"):  # a negative variance: NaN here, refused by the gate below
        sd = np.sqrt(np.diag(r.cov))
    chi = handeye_chi2(r, noise, model_robot)
    out = {
        "date": now_iso(), "translation_mm": (1e3 * p).tolist(), "rotation_uthetadeg": np.rad2deg(u).tolist(),
        "std_mm": (1e3 * sd[3:]).tolist(), "std_deg": np.rad2deg(sd[:3]).tolist(), "rms_px": r.rms_px,
        "views": len(data.X_BE), "rotation_diversity_deg": rotation_diversity_deg(data.X_BE),
        "robot_correction_rms_mm": float(1e3 * np.sqrt(np.mean(r.robot_corrections[:, :3] ** 2))),
        "robot_correction_rms_deg": float(np.rad2deg(np.sqrt(np.mean(r.robot_corrections[:, 3:] ** 2)))),
        "seeds": {k: {"rms_px": v["rms_px"]} for k, v in r.seeds.items()},
        "model_robot_errors": model_robot,
        "quality": {"chi2": chi.to_dict(), "score": float(np.linalg.norm(1e3 * sd[3:]))},
    }
    failed = handeye_gate_failures(r, out["quality"], noise, model_robot)
    if failed:  # print the figures, write nothing, exit 2 saying why
        _print_handeye(args, out, len(data.X_BE), None)
        raise InputError(f"hand-eye calibration rejected: {'; '.join(failed)}; nothing written")
    note = save_hand_eye(args.out or args.calibration, r.X_EC, out, force=args.force, camera=cal.camera,
                         intrinsics=cal.intrinsics)
    _warn("hand-eye calibration accepted", handeye_warnings(out["quality"], noise, model_robot))
    _print_handeye(args, out, len(data.X_BE), note)
    return 0


def _print_handeye(args: argparse.Namespace, out: dict, views: int, note: str | None) -> None:
    from vservo.calib.quality import chi2_label

    if args.json:
        print(json.dumps(out))
        return
    t, a = out["translation_mm"], out["rotation_uthetadeg"]
    print(f"vservo calib handeye: X_EC t = ({t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}) mm ± "
          f"{max(out['std_mm']):.2f} mm, θu = ({a[0]:.3f}, {a[1]:.3f}, {a[2]:.3f})° ± "
          f"{max(out['std_deg']):.3f}°; RMS {out['rms_px']:.3f} px over {views} views; "
          f"χ² {chi2_label(out['quality']['chi2'])}")
    if note:
        print(note)
