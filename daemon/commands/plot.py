"""`vservo plot RUN.mcap --out DIR`: PNGs of a recorded run."""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="write PNG plots of a recorded run",
                       description="Feature paths in the image, feature errors, twists before and after "
                                   "the safety filter, and the 3-D camera path of a recording.")
    p.add_argument("recording", help="an MCAP file written by vservo run")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the PNG files")
    p.add_argument("--salvage", action="store_true", help="plot what is readable of a truncated recording")
    p.add_argument("--json", action="store_true", help="print the written files as one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vservo.drivers.recording.reader import read_recording

    recording = read_recording(args.recording, salvage=args.salvage)
    from vservo.daemon.app.plots import plot_run  # matplotlib loads only for a readable recording

    files = plot_run(recording, args.out)
    if args.json:
        print(json.dumps({"frames": len(recording.frames), "files": [str(f) for f in files]}), flush=True)
    else:
        print(f"vservo plot: {len(recording.frames)} frames -> " + ", ".join(str(f) for f in files))
    return 0
