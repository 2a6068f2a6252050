"""``emns tune``: controller gains designed from an identified plant (``emns sysid``'s params.json).

Prints the designed k_p, k_d, integral gain k_i (its time constant and T_i = k_p/k_i, unless
``controllers.integral.enabled`` is false), estimator model and repetitive gain / lead / Q-filter
with the predicted margins and closed-loop bandwidth on the loop with delay, hold, filter and the
integral term (``control/controllers/design.py``, ``integral.py``), and with ``--out`` writes a
config overlay holding the plant and the gains.  Refuses (exit 3) a poor fit or a design below the margin targets.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> None:
    from server.cli import add_config_arg

    p = sub.add_parser("tune", help="design controller gains from an identified plant (params.json)")
    add_config_arg(p)
    p.add_argument("--params", type=Path, required=True, help="params.json of emns sysid (K, f0, D, T_d)")
    p.add_argument("--pose-rate-hz", type=float, default=None, help="pose rate to design for (default: config)")
    p.add_argument("--pose-latency-s", type=float, default=None,
                   help="part of T_d between capture and arrival of a pose (default: the configured plant's "
                        "for the params' env, else 0)")
    p.add_argument("--name", default=None, help="plant name in the overlay (default: the params' env or 'identified')")
    p.add_argument("--out", type=Path, default=None, help="write a config overlay (YAML) with the plant and gains")
    p.add_argument("--force", action="store_true", help="write the overlay even when the fit or margins are poor")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import yaml

    from control.config import load_config
    from control.controllers.design import Plant, design_controller
    from control.controllers.resolve import loop_of
    from server.tune_jobs import design_problems

    cfg = load_config(args.config)
    try:
        params: dict[str, Any] = json.loads(Path(args.params).read_text())
        name = args.name or params.get("env") or "identified"
        latency = args.pose_latency_s
        if latency is None:
            known = cfg.controllers.plants.get(str(params.get("env")))
            latency = known.pose_latency_s if known is not None else 0.0
        plant = Plant(float(params["K_rad_per_nm"]), float(params["f0_hz"]), float(params["damping"]),
                      float(params["delay_s"]), float(latency))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"emns tune: cannot read the plant from {args.params}: {exc}", file=sys.stderr)
        return 2
    loop = loop_of(cfg, args.pose_rate_hz)
    dc = cfg.controllers.design
    ic = cfg.controllers.integral
    d = design_controller(plant, loop, dc.phase_margin_deg, dc.gain_margin_db,
                          ic.time_constant_s if ic.enabled else None)
    a, r, i = d.attitude, d.repetitive, d.integral
    problems = design_problems(params, a, loop.pose_rate_hz)
    print(f"plant {name}: K = {plant.K_rad_per_nm:.4g} rad/(N m), f0 = {plant.f0_hz:.3g} Hz, D = {plant.damping:.3g}, "
          f"T_d = {1e3 * plant.delay_s:.1f} ms (pose latency {1e3 * plant.pose_latency_s:.1f} ms)")
    print(f"pose {loop.pose_rate_hz:g} Hz, loop {loop.loop_rate_hz:g} Hz")
    print(f"  k_p = {a.kp_nm_per_rad:.4g} N m/rad (k_p K = {a.loop_gain:.3g}), k_d = {a.kd_nms_per_rad:.4g} N m s/rad, "
          f"estimator {a.estimator_model}")
    if i is None:
        print("  integral action off" + (" (no integral gain keeps the margins)" if ic.enabled else ""))
    else:
        met = "" if i.targets_met else f" (target {i.target_time_constant_s:g} s not reachable within the margins)"
        print(f"  k_i = {i.ki_nm_per_rad_s:.4g} N m/(rad s) (T_i = k_p/k_i = {i.integral_time_s:.3g} s): static error "
              f"decays with {i.time_constant_s:.3g} s{met}; k_p lowered from {d.p_only.kp_nm_per_rad:.4g} "
              f"(P alone) for the margins with it")
    pm = "inf (|L| < 1)" if a.phase_margin_deg == float("inf") else f"{a.phase_margin_deg:.1f} deg"
    fc = "-" if a.crossover_hz is None else f"{a.crossover_hz:.2f} Hz"
    print(f"  gain margin {a.gain_margin_db:.2f} dB, phase margin {pm}, crossover {fc}, "
          f"closed-loop bandwidth {a.closed_loop_bandwidth_hz:.2f} Hz")
    print(f"  repetitive: gain {r.gain:.3g}, lead {r.lead_ms:.0f} ms, Q-filter window {r.window} "
          f"(worst per-cycle contraction {r.rho_max:.2f})")
    for p in problems:
        print(f"emns tune: {p}", file=sys.stderr)
    if args.out is not None:
        if problems and not args.force:
            print("emns tune: overlay not written (--force to write it anyway)", file=sys.stderr)
            return 3
        overlay = d.config_overlay()
        overlay["controllers"]["plant"] = name
        overlay["controllers"]["plants"] = {name: {
            "K_rad_per_nm": plant.K_rad_per_nm, "f0_hz": plant.f0_hz, "damping": plant.damping,
            "delay_s": plant.delay_s, "pose_latency_s": plant.pose_latency_s, "pose_rate_hz": plant.pose_rate_hz,
            "source": f"emns tune --params {args.params}"}}
        ki = "off" if i is None else f"{i.ki_nm_per_rad_s:.4g} N m/(rad s), time constant {i.time_constant_s:.3g} s"
        header = (f"# emns tune: gains for plant {name!r} at {loop.pose_rate_hz:g} Hz pose; GM "
                  f"{a.gain_margin_db:.2f} dB, PM {pm}, closed-loop bandwidth {a.closed_loop_bandwidth_hz:.2f} Hz; "
                  f"integral {ki}\n")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(header + yaml.safe_dump(overlay, sort_keys=False))
        print(f"wrote {args.out}")
    return 3 if problems else 0
