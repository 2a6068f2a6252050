"""04 — Open a recording and plot it: α, β and their set-points from an MCAP file.

Reads the ``/telemetry`` channel (one JSON frame per control period) of a trial's or a live
session's ``recording.mcap`` with the ``mcap`` package and plots the estimated and true tip angles
against the set-points into a PNG.  Without ``--mcap`` it runs a short batch trial on the server
first and downloads its recording.

    python examples/04_plot_recording.py --mcap runs/trials/<id>/recording.mcap --out angles.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from mcap.reader import make_reader

from server.client import EmnsClient


def read_angles(path: Path) -> dict[str, list[float]]:
    """Time (s) and angles (deg) of every ``/telemetry`` frame in the recording."""
    cols: dict[str, list[float]] = {k: [] for k in ("t_s", "alpha_deg", "alpha_ref_deg", "alpha_true_deg",
                                                    "beta_deg", "beta_ref_deg")}
    with path.open("rb") as fh:
        for _schema, _channel, message in make_reader(fh).iter_messages(topics=["/telemetry"]):
            f = json.loads(message.data)
            tip, ref, truth = f.get("tip") or {}, f.get("ref") or {}, f.get("truth") or {}
            cols["t_s"].append(f["t"])
            cols["alpha_deg"].append(tip.get("alpha_deg") if tip.get("alpha_deg") is not None else float("nan"))
            cols["beta_deg"].append(tip.get("beta_deg") if tip.get("beta_deg") is not None else float("nan"))
            cols["alpha_ref_deg"].append(ref.get("alpha_deg", float("nan")))
            cols["beta_ref_deg"].append(ref.get("beta_deg", float("nan")))
            cols["alpha_true_deg"].append(truth.get("alpha_deg", float("nan")))
    return cols


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000")
    ap.add_argument("--mcap", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("runs/example04/angles.png"))
    args = ap.parse_args(argv)

    path = args.mcap
    if path is None:
        with EmnsClient(args.url) as emns:
            tid = emns.submit_trial({"name": "example_recording", "environment": "water", "duration_s": 4.0,
                                     "reference": {"axis": "alpha", "amplitude_deg": 4.0, "frequency_hz": 0.5}})
            emns.wait_trial(tid, timeout_s=300)
            path = emns.download(tid, "recording", args.out.with_name("recording.mcap"))
    cols = read_angles(path)
    if not cols["t_s"]:
        print(f"{path} has no /telemetry messages", file=sys.stderr)
        return 1
    fig, ax = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    ax[0].plot(cols["t_s"], cols["alpha_ref_deg"], "k--", lw=1, label="α set-point")
    ax[0].plot(cols["t_s"], cols["alpha_deg"], lw=1, label="α estimated")
    ax[0].plot(cols["t_s"], cols["alpha_true_deg"], lw=1, label="α true (twin)")
    ax[1].plot(cols["t_s"], cols["beta_ref_deg"], "k--", lw=1, label="β set-point")
    ax[1].plot(cols["t_s"], cols["beta_deg"], lw=1, label="β estimated")
    for a, name in zip(ax, ("α (deg)", "β (deg)"), strict=True):
        a.set_ylabel(name)
        a.legend(loc="upper right", fontsize=8)
        a.grid(alpha=0.3)
    ax[1].set_xlabel("t (s)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(f"{len(cols['t_s'])} frames from {path} -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
