"""`vservo replay RUN.mcap`: rerun the pipeline on a recording and say whether the commands match."""

from __future__ import annotations

import argparse
import json
import sys

from vservo.daemon.overrides import add_set_argument


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="rerun the pipeline on a recording and compare the commands",
                       description="Feed a recorded run's frames and robot states through the servo "
                                   "pipeline and compare its twists with the recorded ones: bit for bit "
                                   "when the recording was made in this numeric environment (versions, "
                                   "BLAS core type, SIMD features), else within 1e-9 m/s and rad/s per "
                                   "component. Exit code 0 when they match, 1 when not, 2 for a bad "
                                   "recording.")
    p.add_argument("recording", help="an MCAP file written by vservo run")
    p.add_argument("--config", help="use this config instead of the one in the recording")
    add_set_argument(p)
    p.add_argument("--detections", choices=("auto", "rerun", "recorded"), default="auto",
                   help="rerun the detector on the frames, or use the recorded detections "
                        "(auto: recorded for JPEG recordings, rerun for raw)")
    p.add_argument("--salvage", action="store_true",
                   help="replay what is readable of a truncated recording (after a crash)")
    p.add_argument("--comparison", choices=("auto", "bitwise", "tolerance"), default="auto",
                   help="auto: bit for bit when the recording's numeric environment is this one, else "
                        "within the tolerance; or force either")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vservo.daemon.app.replay import replay
    from vservo.daemon.config import load_config
    from vservo.drivers.recording.reader import read_recording

    recording = read_recording(args.recording, salvage=args.salvage)
    config = load_config(args.config, args.overrides) if args.config else None
    report = replay(recording, config, args.detections, args.comparison)
    if report.comparison == "tolerance" and args.comparison == "auto":
        print(f"vservo replay: recorded in another numeric environment ({report.environment_differences[0]}"
              + (f", and {len(report.environment_differences) - 1} more" if
                 len(report.environment_differences) > 1 else "")
              + f"): commands compared within {report.tolerance:g} m/s, rad/s, not bit for bit",
              file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(report.to_json()), flush=True)
    else:
        how = "bit for bit" if report.comparison == "bitwise" else f"within {report.tolerance:g}"
        verdict = (f"match {how}" if report.commands_match
                   else f"DIFFER {how} ({report.mismatches} of {report.commands})")
        print(f"vservo replay: {report.frames} frames, {report.commands} commands: {verdict} (largest "
              f"difference {report.max_abs_diff:.3g}); detections {report.detections}, tick times "
              f"{report.tick_times}" + ("" if report.complete else "; recording truncated"), flush=True)
    return 0 if report.commands_match else 1
