"""02 — A live attitude sequence: claim the console, hold the deadman, step the set-point.

Claims the operator seat of a running ``emns serve``, switches to attitude control, holds the
deadman over ``/ws/operator`` (the Python client streams at 50 Hz), steps the α set-point through
a few angles and reports, for each step, where the tip really is (the twin's true angle) after the
settling time.  Releases the seat at the end, also on error.

    python examples/02_live_attitude_sequence.py --steps 3 -3 0 --settle-s 3
"""

from __future__ import annotations

import argparse
import sys
import time

from server.client import EmnsClient


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000")
    ap.add_argument("--steps", type=float, nargs="+", default=[3.0, -3.0, 0.0], help="α set-points (deg)")
    ap.add_argument("--settle-s", type=float, default=3.0)
    args = ap.parse_args(argv)

    with EmnsClient(args.url) as emns:
        emns.claim("example-02")
        try:
            emns.set_mode("attitude")
            with emns.teleop() as pad:
                pad.hold(torque_norm=(0.0, 0.0))          # deadman held, no manual torque
                for alpha_deg in args.steps:
                    emns.set_setpoint(alpha_deg=alpha_deg, beta_deg=0.0)
                    time.sleep(args.settle_s)
                    f = emns.state()
                    truth = f.get("truth") or {}
                    true_alpha = truth.get("alpha_deg")
                    est_alpha = (f.get("tip") or {}).get("alpha_deg")
                    print(f"set-point α = {alpha_deg:+5.1f}°: state {f['state']}, estimated α = {est_alpha}, "
                          f"true α = {true_alpha}")
                if pad.error:
                    print(f"operator socket reported: {pad.error}")
            emns.set_mode("idle")
        finally:
            emns.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
