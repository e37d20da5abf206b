"""`vservo replay RUN.mcap`: rerun the pipeline on a recording and say whether the commands match."""

from __future__ import annotations

import argparse
import json

from vservo.daemon.overrides import add_set_argument


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="rerun the pipeline on a recording and compare the commands",
                       description="Feed a recorded run's frames and robot states through the servo "
                                   "pipeline and compare its twists with the recorded ones (bit for bit "
                                   "for the same config and version). Exit code 0 when they match, 1 "
                                   "when not, 2 for a bad recording.")
    p.add_argument("recording", help="an MCAP file written by vservo run")
    p.add_argument("--config", help="use this config instead of the one in the recording")
    add_set_argument(p)
    p.add_argument("--detections", choices=("auto", "rerun", "recorded"), default="auto",
                   help="rerun the detector on the frames, or use the recorded detections "
                        "(auto: recorded for JPEG recordings, rerun for raw)")
    p.add_argument("--salvage", action="store_true",
                   help="replay what is readable of a truncated recording (after a crash)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vservo.daemon.app.replay import replay
    from vservo.daemon.config import load_config
    from vservo.drivers.recording.reader import read_recording

    recording = read_recording(args.recording, salvage=args.salvage)
    config = load_config(args.config, args.overrides) if args.config else None
    report = replay(recording, config, args.detections)
    if args.json:
        print(json.dumps(report.to_json()), flush=True)
    else:
        verdict = "match" if report.commands_match else f"DIFFER ({report.mismatches} of {report.commands})"
        print(f"vservo replay: {report.frames} frames, {report.commands} commands: {verdict}; "
              f"detections {report.detections}, tick times {report.tick_times}"
              + ("" if report.complete else "; recording truncated"), flush=True)
    return 0 if report.commands_match else 1
