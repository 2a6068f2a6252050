"""Workspace figures against brute-force direction sweeps and scipy's LP, and ``emns workspace``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.optimize import linprog

from control.allocation import allocate, allocation_matrix
from control.config import Config
from control.magnetics import MpemModel
from control.workspace import (
    exact_isotropic_torque_nm,
    exact_max_torque_along_nm,
    isotropic_field_t,
    pinv_isotropic_torque_nm,
    pinv_max_torque_along_nm,
    plane_basis,
)
from server.cli import main

I_MAX = 45.0


def _lp_max_torque(lam: np.ndarray, u: np.ndarray, i_max: float) -> float:
    """max s s.t. Λ i = s u, −ī ≤ i ≤ ī (variables [i, s]), by scipy's HiGHS (scaled to O(1))."""
    scale = np.linalg.norm(lam, 2) * i_max
    a_eq = np.hstack([lam * i_max / scale, -u[:, None] / scale])
    res = linprog(c=[0, 0, 0, -1.0], A_eq=a_eq, b_eq=np.zeros(3), bounds=[(-1, 1)] * 3 + [(0, None)],
                  method="highs")
    assert res.status == 0
    return float(res.x[3])


def _poses(config: Config, navion: MpemModel, rng: np.random.Generator, k: int):
    w2m = config.mpem_to_world.inverse()
    for _ in range(k):
        p_w = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.25, 0.55)])
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        p_m = w2m.apply(p_w)
        yield p_m, n, allocation_matrix(n, p_m, navion, config.tip.m_abs_am2, config.tip.lever_m)


def test_max_torque_along_direction_matches_lp(config: Config, navion: MpemModel, rng: np.random.Generator) -> None:
    for _, n, lam in _poses(config, navion, rng, 20):
        for _ in range(5):
            u = np.cross(n, rng.normal(size=3))
            u /= np.linalg.norm(u)
            s = exact_max_torque_along_nm(lam, n, u, I_MAX)
            assert s == pytest.approx(_lp_max_torque(lam, u, I_MAX), rel=1e-7)
            assert s >= pinv_max_torque_along_nm(lam, u, I_MAX) * (1 - 1e-12)
        # the constrained allocator realises 0.999 s* along u (ε → 0 limit)
        r = allocate(lam, 0.999 * s * u, I_MAX, eps=1e-10)
        assert r.residual_rel < 1e-5 and np.abs(r.currents_a).max() <= I_MAX


def test_isotropic_figures_are_minima_over_directions(config: Config, navion: MpemModel,
                                                      rng: np.random.Generator) -> None:
    theta = np.linspace(0.0, np.pi, 721)  # both figures are even in u
    for p_m, n, lam in _poses(config, navion, rng, 10):
        basis = plane_basis(n)
        dirs = (basis @ np.stack([np.cos(theta), np.sin(theta)])).T
        pinv_sweep = min(pinv_max_torque_along_nm(lam, u, I_MAX) for u in dirs)
        exact_sweep = min(exact_max_torque_along_nm(lam, n, u, I_MAX) for u in dirs)
        pinv_iso = pinv_isotropic_torque_nm(lam, n, I_MAX)
        exact_iso = exact_isotropic_torque_nm(lam, n, I_MAX)
        assert pinv_iso <= pinv_sweep * (1 + 1e-9) and pinv_iso >= pinv_sweep * (1 - 1e-4)
        assert exact_iso <= exact_sweep * (1 + 1e-9) and exact_iso >= exact_sweep * (1 - 1e-4)
        assert exact_iso >= pinv_iso * (1 - 1e-12)
        # field: sweep the sphere (Fibonacci points), |b| along u is ī / ‖A_b⁻¹ u‖∞
        a_b = navion.actuation_matrix(p_m)[:3]
        k = np.arange(20000) + 0.5
        z = 1 - 2 * k / k.size
        phi = np.pi * (1 + 5**0.5) * k
        sph = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], axis=1)
        field_sweep = float((I_MAX / np.abs(np.linalg.solve(a_b, sph.T)).max(axis=0)).min())
        field_iso = isotropic_field_t(a_b, I_MAX)
        assert field_iso <= field_sweep * (1 + 1e-9) and field_iso >= field_sweep * (1 - 2e-3)


def test_workspace_command(tmp_path, config: Config) -> None:
    rc = main(["workspace", "--distance-m", "0.3", "0.437", "0.549", "--out", str(tmp_path), "--grid", "3"])
    assert rc == 0
    report = json.loads((tmp_path / "workspace.json").read_text())
    np.testing.assert_allclose(report["n_world"], config.world_from_holder.rotation[:, 2])
    assert [d["distance_m"] for d in report["distances"]] == [0.3, 0.437, 0.549]
    pinv = np.array([d["pinv_torque_unm"] for d in report["distances"]])
    exact = np.array([d["constrained_torque_unm"] for d in report["distances"]])
    field = np.array([d["field_mt"] for d in report["distances"]])
    assert pinv.shape == exact.shape == field.shape == (3, 3, 3)
    assert np.all(exact >= pinv * (1 - 1e-12)) and np.all(pinv > 0)
    for grid in (pinv, exact, field):
        assert np.all(np.diff(grid, axis=0) < 0)  # every point weaker further from the cover
    # docs/architecture.md §3 scale: pinv realises ≈ 5.5, 2.2, 1.1 µN m in every direction ⟂ n at the centre
    centre = [d["summary"]["pinv_torque_unm"]["centre"] for d in report["distances"]]
    np.testing.assert_allclose(centre, [5.5, 2.2, 1.1], rtol=0.05)
    for d in report["distances"]:
        png = tmp_path / d["figure"]
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_workspace_command_rejects_bad_arguments(tmp_path) -> None:
    with pytest.raises(SystemExit):
        main(["workspace", "--distance-m", "0.3", "--out", str(tmp_path), "--grid", "0"])
    with pytest.raises(SystemExit):
        main(["workspace", "--distance-m", "-0.3", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        main(["workspace", "--distance-m", "0.3", "--out", str(tmp_path), "--n-dir", "w"])
