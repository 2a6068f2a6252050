"""ActuationCache: A(p) within the stated error bounds of the exact model, re-evaluated beyond the tolerance."""

from __future__ import annotations

import numpy as np
import pytest

from control.actuation_cache import ActuationCache
from control.magnetics.wrench import allocation_from_actuation

TOL_M = 2.5e-4


def _points_m(config, rng, n: int = 12) -> np.ndarray:
    """Magnet positions in M over the working range: 0.2-0.55 m from the cover, ±40 mm laterally."""
    w2m = config.mpem_to_world.inverse()
    pts = np.column_stack([rng.uniform(-0.04, 0.04, n), rng.uniform(-0.04, 0.04, n), rng.uniform(0.2, 0.55, n)])
    return np.array([w2m.apply(p) for p in pts])


def _unit(rng) -> np.ndarray:
    d = rng.standard_normal(3)
    return d / np.linalg.norm(d)


def test_within_tolerance_errors_stay_within_the_bounds(config, navion, rng) -> None:
    """At displacements d up to tol, per coil (r: distance to its nearest source; an order-n multipole
    falls as r^-(n+2), n ≤ 3): b rows within ½|∇²b| d² ≤ 15 (d/r)² relative, g rows within
    |∇g| d ≤ 6 d / r, the torque allocation matrix Λ within 0.05 %; the first-order b correction beats
    holding A (zeroth order) by > 10x."""
    tip = config.tip
    for p0 in _points_m(config, rng):
        cache = ActuationCache(navion, TOL_M)
        cache.actuation_matrix(p0)
        # the length scale of each coil's field: its nearest source (multipoles up to octupole)
        r = np.array([np.linalg.norm(c.positions_m - p0, axis=1).min() for c in navion.coils])
        for frac in (0.25, 0.5, 0.999):
            d = frac * TOL_M
            p = p0 + d * _unit(rng)
            a = cache.actuation_matrix(p)
            exact = navion.actuation_matrix(p)
            held = navion.actuation_matrix(p0)
            b_scale = np.linalg.norm(exact[:3], axis=0)
            g_scale = np.linalg.norm(exact[3:], axis=0)
            err_b = np.linalg.norm(a[:3] - exact[:3], axis=0) / b_scale
            err_g = np.linalg.norm(a[3:] - exact[3:], axis=0) / g_scale
            err_b_held = np.linalg.norm(held[:3] - exact[:3], axis=0) / b_scale
            assert np.all(err_b <= 15.0 * (d / r) ** 2), (err_b / (d / r) ** 2)
            assert np.all(err_g <= 6.0 * d / r), (err_g / (d / r))
            assert err_b.max() < 0.1 * err_b_held.max()
            n = _unit(rng)
            lam, lam_exact = (allocation_from_actuation(m, n, tip.m_abs_am2, tip.lever_m) for m in (a, exact))
            assert np.linalg.norm(lam - lam_exact) <= 5e-4 * np.linalg.norm(lam_exact)
    assert cache.evaluations == 1


def test_beyond_tolerance_is_the_exact_model_and_zero_tolerance_always_is(config, navion, rng) -> None:
    p0 = _points_m(config, rng, 1)[0]
    cache = ActuationCache(navion, TOL_M)
    np.testing.assert_array_equal(cache.actuation_matrix(p0), navion.actuation_matrix(p0))
    p1 = p0 + 1.01 * TOL_M * _unit(rng)
    np.testing.assert_array_equal(cache.actuation_matrix(p1), navion.actuation_matrix(p1))
    assert cache.evaluations == 2
    exact = ActuationCache(navion, 0.0)
    for k in range(3):
        p = p0 + 1e-5 * k * _unit(rng)
        np.testing.assert_array_equal(exact.actuation_matrix(p), navion.actuation_matrix(p))
    assert exact.evaluations == 3
    # the caller's copy is its own: changing it does not change the cache
    a = cache.actuation_matrix(p1)
    a[:] = 0.0
    np.testing.assert_array_equal(cache.actuation_matrix(p1), navion.actuation_matrix(p1))
    cache.invalidate()
    cache.actuation_matrix(p0)
    assert cache.evaluations == 3


def test_rejects_a_bad_tolerance(navion) -> None:
    for bad in (-1e-3, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="tol_m"):
            ActuationCache(navion, bad)


def test_refresh_re_expands_beyond_half_the_tolerance_only(config, navion, rng) -> None:
    """``refresh`` (slack time): nothing within tol/2 of the cached point; beyond it, the exact
    model at the last position asked, which the next period then gets without evaluating."""
    p0 = _points_m(config, rng, 1)[0]
    cache = ActuationCache(navion, TOL_M)
    assert not cache.refresh()                        # nothing asked yet
    cache.actuation_matrix(p0)
    assert not cache.refresh() and cache.evaluations == 1
    u = _unit(rng)
    near = cache.actuation_matrix(p0 + 0.49 * TOL_M * u)
    assert not cache.refresh() and cache.evaluations == 1
    np.testing.assert_array_equal(cache.actuation_matrix(p0 + 0.49 * TOL_M * u), near)
    p1 = p0 + 0.51 * TOL_M * u
    first_order = cache.actuation_matrix(p1)
    assert cache.evaluations == 1
    assert cache.refresh() and cache.evaluations == 2
    np.testing.assert_array_equal(cache.actuation_matrix(p1), navion.actuation_matrix(p1))
    assert not np.array_equal(first_order, navion.actuation_matrix(p1))
    assert not cache.refresh() and cache.evaluations == 2
    # the position kept is a copy: changing the caller's array afterwards changes nothing
    p2 = p1 + 0.6 * TOL_M * u
    cache.actuation_matrix(p2)
    p2[:] = p1
    assert cache.refresh()
    np.testing.assert_array_equal(cache.actuation_matrix(p1 + 0.6 * TOL_M * u),
                                  navion.actuation_matrix(p1 + 0.6 * TOL_M * u))
