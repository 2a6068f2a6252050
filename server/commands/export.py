"""``emns export FILE.mcap --csv DIR``: a recording (also a truncated one) to one CSV per channel."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="convert an MCAP recording to CSV (one file per channel)")
    p.add_argument("recording", type=Path, help="an .mcap file written by the console or a trial")
    p.add_argument("--csv", type=Path, required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from control.recording import export_csv

    if not args.recording.is_file():
        raise SystemExit(f"emns export: no such file {args.recording}")
    written = export_csv(args.recording, args.csv)
    for topic, path in written.items():
        n = sum(1 for _ in path.open()) - 1
        print(f"{topic}: {n} rows -> {path}")
    if not written:
        print("no messages in the recording")
    return 0
