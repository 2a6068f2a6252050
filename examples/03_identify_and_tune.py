"""03 — Identify and tune on the live loop: fit the plant at the present pose, confirm, apply, revert.

Claims the operator seat of a running ``emns serve``, runs a multisine identification at the pose
the tip is at (a realtime trial on the live loop), prints the fit (K, f0, D, T_d with standard
errors, σ_nl/σ_n) and the proposal the gain rule makes from it (k_p, k_d, estimator model,
repetitive gain/lead/Q-filter, predicted margins and bandwidth).  With ``--apply`` it confirms the
proposal (the only way gains reach the loop), shows the gains in effect, and with ``--revert`` puts
the earlier ones back.  A refused proposal (poor fit, margins below target) prints why and exits 3.
Releases the seat at the end, also on error.

    python examples/03_identify_and_tune.py --period-s 2 --realisations 4 --periods 4 --apply --revert
"""

from __future__ import annotations

import argparse
import sys

from server.client import EmnsClient, EmnsError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000")
    ap.add_argument("--axis", choices=("alpha", "beta"), default="alpha")
    ap.add_argument("--period-s", type=float, default=2.0, help="multisine period (s); resolution 1/period")
    ap.add_argument("--realisations", type=int, default=4)
    ap.add_argument("--periods", type=int, default=4, help="periods per realisation (the first is dropped)")
    ap.add_argument("--apply", action="store_true", help="confirm and apply the proposal")
    ap.add_argument("--revert", action="store_true", help="after --apply, put the earlier gains back")
    args = ap.parse_args(argv)

    with EmnsClient(args.url) as emns:
        emns.claim("example-03")
        try:
            job = emns.identify(axis=args.axis, period_s=args.period_s, realisations=args.realisations,
                                periods=args.periods)
            print(f"identification {job['id']}: {job['duration_s']:g} s at α, β = {job['hold_deg']} deg")
            job = emns.wait_identification(job["id"], progress=lambda f, s: print(f"  {s} {100 * f:.0f} %"))
            p = job["fit"]["params"]
            for key, unit in (("K_rad_per_nm", "rad/(N m)"), ("f0_hz", "Hz"), ("damping", ""), ("delay_s", "s")):
                print(f"  {key:13s} = {p[key]:.4g} ± {p[key + '_se']:.2g} {unit}")
            print(f"  median sigma_nl/sigma_n = {p['sigma_ratio_median']:.2f} over {p['n_lines']} lines")
            prop = emns.proposal(job["proposal_id"])
            r = prop.get("repetitive") or {}
            if "kp_nm_per_rad" in prop:
                print(f"proposal {prop['id']}: k_p = {prop['kp_nm_per_rad']:.4g} N m/rad, k_d = "
                      f"{prop['kd_nms_per_rad']:.3g} N m s/rad, estimator {prop['estimator_model']}, repetitive "
                      f"gain {r['gain']:.3g} lead {r['lead_ms']:g} ms window {r['window']}; GM "
                      f"{prop['gain_margin_db']} dB, PM {prop['phase_margin_deg']} deg, closed-loop bandwidth "
                      f"{prop['closed_loop_bandwidth_hz']:.2f} Hz")
            if not prop["acceptable"]:
                print("proposal refused: " + "; ".join(prop["problems"]))
                return 3
            if args.apply:
                g = emns.apply_proposal(prop["id"])
                print(f"applied: gains in effect from {g['in_effect']['source']} "
                      f"(k_p {g['in_effect']['kp_nm_per_rad']:.4g}), previous from {g['previous']['source']}")
                if args.revert:
                    g = emns.revert_gains()
                    print(f"reverted: gains in effect from {g['in_effect']['source']}")
        except EmnsError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        finally:
            emns.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
