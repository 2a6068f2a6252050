"""01 — A scripted trial over REST with the Python client.

Submits the paper's α-tracking experiment at 437 mm (a short version) to a running ``emns serve``
as a batch trial (a separate digital twin, as fast as possible), shows its progress, prints the
metrics (RMSE on the true tip angle, current use, allocation residuals) and saves the figure.

    emns serve &                       # in another terminal
    python examples/01_scripted_trial.py --duration-s 8 --out runs/example01
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from server.client import EmnsClient


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000")
    ap.add_argument("--duration-s", type=float, default=12.0)
    ap.add_argument("--out", type=Path, default=Path("runs/example01"))
    args = ap.parse_args(argv)

    spec = {
        "name": "example_alpha_437mm",
        "environment": "vessel",
        "tip_distance_m": 0.437,
        "controller": "attitude",
        "allocation": "constrained",
        "reference": {"axis": "alpha", "amplitude_deg": 4.0, "frequency_hz": 0.5},
        "duration_s": args.duration_s,
        "seed": 1,
    }
    with EmnsClient(args.url) as emns:
        tid = emns.submit_trial(spec, realtime=False)
        print(f"trial {tid} submitted")
        rec = emns.wait_trial(tid, timeout_s=600,
                              progress=lambda frac, status: print(f"  {status:9s} {100 * frac:5.1f} %", flush=True))
        metrics = rec["metrics"] or {}
        for key in sorted(k for k in metrics if k.startswith("rmse")):
            print(f"{key}: {json.dumps(metrics[key])}")
        print(json.dumps({k: v for k, v in sorted(metrics.items()) if not isinstance(v, dict)}, indent=2))
        fig = emns.download(tid, "figure", args.out / "figure.png")
        print(f"figure: {fig}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
