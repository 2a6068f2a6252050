"""``emns bench --out FILE.json``: run every benchmark suite and write/print the figures."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    from server.cli import add_config_arg

    p = sub.add_parser("bench", help="run the benchmarks and write the figures as JSON")
    add_config_arg(p)
    p.add_argument("--out", type=Path, default=Path("bench.json"))
    p.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    p.add_argument("--only", nargs="*", default=None, help="suite names to run (e.g. magnetics allocation)")
    p.set_defaults(func=run)


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def run(args: argparse.Namespace) -> int:
    from control.benchmarks import SUITES

    report: dict = {"machine": machine(), "suites": {}}
    for mod_name in SUITES:
        short = mod_name.rsplit(".", 1)[-1]
        if args.only and short not in args.only:
            continue
        print(f"[bench] {short} ...", flush=True)
        mod = importlib.import_module(mod_name)
        figures = mod.run(quick=args.quick, config_overlays=args.config)
        report["suites"][short] = figures
        print(json.dumps(figures, indent=2), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"[bench] wrote {args.out}")
    return 0
