"""``emns info``: a summary of the configured system (field model, limits, frames)."""

from __future__ import annotations

import argparse
import json

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    from server.cli import add_config_arg

    p = sub.add_parser("info", help="print the configured system summary")
    add_config_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from control.config import load_config
    from control.magnetics import load_mpem

    cfg = load_config(args.config)
    model = load_mpem(cfg.resolve(cfg.magnetics.model_file))
    w2m = cfg.mpem_to_world.inverse()
    summary = {
        "field_model": str(cfg.magnetics.model_file),
        "coils": list(model.coil_names),
        "sources_per_coil": [c.positions_m.shape[0] for c in model.coils],
        "order": max(c.order for c in model.coils),
        "current_limit_a": cfg.coils.current_limit_a,
        "tip_m_abs_am2": cfg.tip.m_abs_am2,
        "lever_m": cfg.tip.lever_m,
        "field_at_45a_per_coil_mt": {},
    }
    for d in (0.3, 0.437, 0.549):
        a = model.actuation_matrix(w2m.apply(np.array([0.0, 0.0, d])))
        summary["field_at_45a_per_coil_mt"][f"{d * 1000:.0f}mm"] = [
            round(float(x), 3) for x in np.linalg.norm(a[:3], axis=0) * cfg.coils.current_limit_a * 1e3
        ]
    print(json.dumps(summary, indent=2))
    return 0
