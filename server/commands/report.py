"""``emns report --out DIR``: reproduce the paper's experiments on the batch twin → REPORT.md."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    from server.cli import add_config_arg

    p = sub.add_parser("report", help="run the paper's experiments on the batch twin and write REPORT.md")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--quick", action="store_true", help="shortened runs (a smoke test, not the report's numbers)")
    p.add_argument("--publish", type=Path, default=None,
                   help="also copy REPORT.md and its figures here (e.g. docs/reproduction)")
    add_config_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from control.report import run_report

    bar = tqdm(total=100, desc="report", unit="%", bar_format="{desc}: {bar}| {n:.0f}% [{elapsed}]")

    def progress(what: str, frac: float) -> None:
        bar.set_description(what)
        bar.n = 0 if frac is None else round(frac * 100)
        bar.refresh()

    try:
        path, rows = run_report(args.out, quick=args.quick, overlays=args.config, progress=progress)
    finally:
        bar.close()
    for r in rows:
        print(f"[{r.verdict:>8}] {r.claim}: paper {r.paper}, ours {r.ours}")
    print(f"wrote {path}")
    if args.publish is not None:
        dest = args.publish
        (dest / "figures").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, dest / "REPORT.md")
        shutil.copyfile(args.out / "ROBUSTNESS.md", dest / "ROBUSTNESS.md")
        shutil.copyfile(args.out / "claims.json", dest / "claims.json")
        for old in (dest / "figures").glob("*.png"):   # figures of earlier layouts must not linger
            old.unlink()
        for fig in (args.out / "figures").glob("*.png"):
            shutil.copyfile(fig, dest / "figures" / fig.name)
        print(f"published to {dest}")
    return 0
