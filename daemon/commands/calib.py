"""`vservo calib capture | intrinsics | handeye`: CMM-style calibration (issue 6; calib/)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from vservo.daemon.overrides import add_set_argument
from vservo.servo.errors import InputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calib", help="calibrate the camera (intrinsics) and the hand-eye transform",
                       description="CMM-style calibration: the arm carries the camera through a 3-D grid "
                                   "of poses; linear, eigenvalue and nonlinear intrinsics; hand-eye.")
    calib_sub = p.add_subparsers(dest="calib_command", metavar="STEP", required=True)
    _register_capture(calib_sub)
    _register_intrinsics(calib_sub)
    _register_handeye(calib_sub)


# ---------------------------------------------------------------- argument helpers

def _triple(text: str, kind: type = float) -> tuple:
    try:
        v = tuple(kind(x) for x in text.lower().replace("x", ",").split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not three numbers like 3x3x2") from None
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"'{text}' needs three values")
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
    p.add_argument("--grid", type=lambda s: _triple(s, int), default=(3, 3, 2), help="poses per axis (3x3x2)")
    p.add_argument("--extent-mm", type=_triple, default=(100.0, 100.0, 80.0), help="grid size (100x100x80)")
    p.add_argument("--standoff-mm", type=float, default=300.0, help="grid centre above the tag (300)")
    p.add_argument("--roll-deg", type=float, default=15.0, help="alternating roll about the optical axis")
    p.add_argument("--frames", type=int, default=3, help="frames averaged per pose (3)")
    p.add_argument("--settle-s", type=float, default=0.3)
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
    if args.frames < 1 or min(args.grid) < 1 or args.standoff_mm <= 0:
        raise InputError("--frames, --grid and --standoff-mm must be positive")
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
    p.add_argument("--sigma-px", type=float, default=0.2,
                   help="detector noise per coordinate assumed by the χ² test (0.2 px)")
    p.add_argument("--out", metavar="FILE", help="write the calibration file the daemon reads (YAML/JSON)")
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
    from vservo.calib.quality import gate_failures
    from vservo.calib.report import write_report

    if args.sigma_px <= 0:
        raise InputError("--sigma-px must be positive")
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
    if args.out:
        cam, _ = opencv_camera(results[chosen])
        s = {k: v for k, v in summaries[chosen].items() if k not in ("fx", "fy", "cx", "cy", "dist", "width",
                                                                      "height")}
        notes.append(save_intrinsics(args.out, cam, s, force=args.force))
    if args.report:
        r = results[chosen]
        notes.append("report: " + ", ".join(write_report(args.report, r, lattice.uv, objs[chosen]["umap"],
                                                          objs[chosen]["cv"], summaries[chosen])))
    _print_intrinsics(args, summaries, chosen, notes)
    return 0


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
    sd = s["std"]
    q = s["quality"]
    chi = "passed" if q["chi2"]["passed"] else "FAILED"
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
    p.add_argument("--sigma-px", type=float, default=0.2, help="corner noise per coordinate (0.2 px)")
    p.add_argument("--robot-sigma-mm", type=float, default=0.2, help="robot translation error per axis")
    p.add_argument("--robot-sigma-deg", type=float, default=0.0115, help="robot rotation error per axis")
    p.add_argument("--min-diversity-deg", type=float, default=3.0,
                   help="refuse motion sets rotating less than this about a second axis")
    p.add_argument("--trust-robot", action="store_true", help="do not model robot pose errors")
    _common_output(p)
    p.set_defaults(func=run_handeye)


def run_handeye(args: argparse.Namespace) -> int:
    from vservo.calib import dataset as ds
    from vservo.calib.calibration_file import load, now_iso, save_hand_eye
    from vservo.calib.handeye import NoiseModel, calibrate_handeye, rotation_diversity_deg
    from vservo.calib.quality import chi2_test
    from vservo.servo.se3 import pose_to_rotvec

    if min(args.sigma_px, args.robot_sigma_mm, args.robot_sigma_deg) <= 0:
        raise InputError("--sigma-px, --robot-sigma-mm and --robot-sigma-deg must be positive")
    cal = load(args.calibration)
    if cal.camera is None:
        raise InputError(f"{args.calibration} holds no intrinsics: run `vservo calib intrinsics --out` first")
    data = ds.load(args.dataset).to_handeye(cal.camera, args.tag_id)
    noise = NoiseModel(args.sigma_px, args.robot_sigma_mm / 1000.0, float(np.deg2rad(args.robot_sigma_deg)))
    r = calibrate_handeye(data, noise, model_robot=not args.trust_robot,
                          min_diversity_deg=args.min_diversity_deg)
    p, u = pose_to_rotvec(r.X_EC)
    sd = np.sqrt(np.diag(r.cov))
    # whitened residuals: image / σ_px and, with robot errors modelled, the priors δ / σ_robot;
    # RSS ~ χ²(count − parameters) = χ²(2·points − 12) either way
    seen = np.all(np.isfinite(r.residuals_px), axis=2)
    white = [r.residuals_px[seen].ravel() / args.sigma_px]
    n_params = 12
    if not args.trust_robot:
        w = np.array([noise.sigma_t_m] * 3 + [noise.sigma_r_rad] * 3)
        white.append((r.robot_corrections / w).ravel())
        n_params += 6 * len(data.X_BE)
    chi = chi2_test(np.concatenate(white), 1.0, n_params)
    out = {
        "date": now_iso(), "translation_mm": (1e3 * p).tolist(), "rotation_uthetadeg": np.rad2deg(u).tolist(),
        "std_mm": (1e3 * sd[3:]).tolist(), "std_deg": np.rad2deg(sd[:3]).tolist(), "rms_px": r.rms_px,
        "views": len(data.X_BE), "rotation_diversity_deg": rotation_diversity_deg(data.X_BE),
        "robot_correction_rms_mm": float(1e3 * np.sqrt(np.mean(r.robot_corrections[:, :3] ** 2))),
        "robot_correction_rms_deg": float(np.rad2deg(np.sqrt(np.mean(r.robot_corrections[:, 3:] ** 2)))),
        "seeds": {k: {"rms_px": v["rms_px"]} for k, v in r.seeds.items()},
        "model_robot_errors": not args.trust_robot,
        "quality": {"chi2": chi.to_dict(), "score": float(np.linalg.norm(1e3 * sd[3:]))},
    }
    note = save_hand_eye(args.out or args.calibration, r.X_EC, out, force=args.force)
    if args.json:
        print(json.dumps(out))
    else:
        t, a = out["translation_mm"], out["rotation_uthetadeg"]
        print(f"vservo calib handeye: X_EC t = ({t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}) mm ± "
              f"{max(out['std_mm']):.2f} mm, θu = ({a[0]:.3f}, {a[1]:.3f}, {a[2]:.3f})° ± "
              f"{max(out['std_deg']):.3f}°; "
              f"RMS {r.rms_px:.3f} px over {len(data.X_BE)} views")
        print(note)
    return 0
