"""Field-model benchmark: MPEM evaluation and Λ(n, p) per pose (target ≤ 50 µs per pose)."""

from __future__ import annotations

import numpy as np

from benchmarks.timing import summary_us, time_calls
from control.config import load_config
from control.magnetics import allocation_matrix, load_mpem


def run(quick: bool = False, config_overlays: list | None = None) -> dict:
    cfg = load_config(config_overlays)
    model = load_mpem(cfg.resolve(cfg.magnetics.model_file))
    p = cfg.mpem_to_world.inverse().apply(np.array([0.0, 0.0, 0.437]))
    n = np.array([1.0, 0.0, 0.0])
    reps = 500 if quick else 5000
    pts = p + np.random.default_rng(0).normal(scale=0.01, size=(1000, 3))
    batch = time_calls(lambda: model.actuation_matrix(pts), 20 if quick else 200) / 1000.0
    return {
        "actuation_matrix_single_pose": summary_us(time_calls(lambda: model.actuation_matrix(p), reps)),
        "field_and_lambda_per_pose": summary_us(
            time_calls(lambda: allocation_matrix(n, p, model, cfg.tip.m_abs_am2, cfg.tip.lever_m), reps),
            target_p99_us=50.0,
        ),
        "actuation_matrix_batched_1000_per_pose": summary_us(batch),
    }
