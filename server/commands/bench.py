"""``emns bench --out FILE.json``: run the benchmark suites of the repository's ``benchmarks/``
folder (not part of the installed packages) and write/print the figures."""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import os
import platform
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def register(sub: argparse._SubParsersAction) -> None:
    from server.cli import add_config_arg

    p = sub.add_parser("bench", help="run the benchmarks (the repository's benchmarks/) and write the figures as JSON")
    add_config_arg(p)
    p.add_argument("--out", type=Path, default=Path("bench.json"))
    p.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    p.add_argument("--only", nargs="*", default=None, help="suite names to run (e.g. runtime server)")
    p.add_argument("--duration-s", type=float, default=None,
                   help="measurement time of the live server benchmark (default 60 s, 8 s with --quick)")
    p.add_argument("--repo", type=Path, default=None,
                   help="checkout holding benchmarks/ (default: this package's checkout, else the current directory)")
    p.set_defaults(func=run)


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def find_repo(explicit: Path | None) -> Path | None:
    """The checkout whose ``benchmarks/__init__.py`` to use: ``explicit``, else the one this
    package lives in (an editable install or a source run), else the current directory."""
    for cand in ([explicit] if explicit is not None else [REPO, Path.cwd()]):
        if (cand / "benchmarks" / "__init__.py").is_file():
            return cand.resolve()
    return None


def run(args: argparse.Namespace) -> int:
    repo = find_repo(args.repo)
    if repo is None:
        print("emns bench: no benchmarks/ folder found (the benchmarks ship with the repository, not the wheel):"
              " run it from a checkout or pass --repo", file=sys.stderr)
        return 2
    if args.duration_s is not None and not args.duration_s > 0:
        print("emns bench: --duration-s must be > 0", file=sys.stderr)
        return 2
    sys.path.insert(0, str(repo))
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(repo), os.environ.get("PYTHONPATH")) if p)
    from benchmarks import SUITES

    unknown = sorted(set(args.only or ()) - set(SUITES))
    if unknown:
        print(f"emns bench: unknown suite(s) {unknown}; the suites are {SUITES}", file=sys.stderr)
        return 2
    report: dict = {"machine": machine(), "suites": {}}
    for short in SUITES:
        if args.only and short not in args.only:
            continue
        print(f"[bench] {short} ...", flush=True)
        mod = importlib.import_module(f"benchmarks.{short}")
        kw = {"quick": args.quick, "config_overlays": args.config}
        if args.duration_s is not None and "duration_s" in inspect.signature(mod.run).parameters:
            kw["duration_s"] = args.duration_s
        figures = mod.run(**kw)
        report["suites"][short] = figures
        print(json.dumps(figures, indent=2), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"[bench] wrote {args.out}")
    return 0
