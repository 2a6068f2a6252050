"""``emns trial run SPEC.yaml --out DIR``: a scripted trial on the batch twin (docs/architecture.md §7.2)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    from server.cli import add_config_arg

    p = sub.add_parser("trial", help="scripted trials")
    tsub = p.add_subparsers(dest="trial_command", required=True)
    r = tsub.add_parser("run", help="run a trial spec on the batch twin and write its outputs")
    r.add_argument("spec", type=Path, help="trial spec (YAML or JSON), e.g. config/trials/alpha_437mm.yaml")
    r.add_argument("--out", type=Path, required=True, help="output directory")
    r.add_argument("--duration-s", type=float, default=None, help="override the spec's duration")
    add_config_arg(r)
    r.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys

    from pydantic import ValidationError
    from tqdm import tqdm

    from control.trials import load_spec, run_trial

    try:
        spec = load_spec(args.spec)
        if args.duration_s is not None:
            spec = spec.model_copy(update={"duration_s": args.duration_s})
            spec = type(spec).model_validate(spec.model_dump())
    except (OSError, ValueError, ValidationError) as exc:
        print(f"emns trial: {args.spec}: {exc}", file=sys.stderr)
        return 2
    bar = tqdm(total=100, desc=spec.name, unit="%", bar_format="{l_bar}{bar}| {n:.0f}/{total} [{elapsed}<{remaining}]")

    def progress(frac: float) -> None:
        bar.n = round(frac * 100, 1)
        bar.refresh()

    try:
        result = run_trial(spec, args.config, args.out, progress=progress)
    finally:
        bar.close()
    m = result["metrics"]
    summary = {k: m[k] for k in ("rmse_deg", "max_abs_current_a", "mean_current_norm_a", "constraint_active_fraction",
                                 "torque_residual_rel_median_active", "clip_residual_rel_median_active",
                                 "pinv_violation_fraction")}
    summary["timing_s"] = result["timing_s"]   # start-up, loop, outputs (wall, s)
    print(json.dumps(summary, indent=2))
    print(f"wrote {args.out}/metrics.json, timeseries.csv, figure.png, recording.mcap")
    return 0
