"""Wrench and allocation matrix against finite differences and the structure of Eq. current_to_torque."""

from __future__ import annotations

import numpy as np

from control.frames import skew
from control.magnetics import MpemModel, allocation_matrix, effective_torque, gradient_five, m_g


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def test_force_matrix_is_gradient_of_energy(navion: MpemModel, rng: np.random.Generator) -> None:
    """``M_g(m) g = ∇(m·b)`` with b from the model, differentiated numerically."""
    i = np.array([20.0, -15.0, 30.0])
    for _ in range(20):
        p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.3, 0.0), rng.uniform(-0.1, 0.1)])
        m = 5.5e-4 * _unit(rng)
        _, g = navion.field(p, i)
        h = 1e-6
        energy = [m @ navion.field(p + h * e, i)[0] - m @ navion.field(p - h * e, i)[0] for e in np.eye(3)]
        fd = np.array(energy) / (2 * h)
        np.testing.assert_allclose(m_g(m) @ gradient_five(g), fd, rtol=1e-6, atol=1e-15)


def test_allocation_structure(navion: MpemModel, rng: np.random.Generator) -> None:
    for _ in range(200):
        p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.35, 0.0), rng.uniform(-0.1, 0.1)])
        n = _unit(rng)
        lam = allocation_matrix(n, p, navion, 5.5e-4, 0.01)
        assert lam.shape == (3, 3)
        assert np.abs(n @ lam).max() <= 1e-12 * np.abs(lam).max()
        s = np.linalg.svd(lam, compute_uv=False)
        assert s[1] > 1e-6 * s[0] and s[2] <= 1e-10 * s[0]  # rank 2 at regular poses


def test_allocation_equals_direct_wrench(navion: MpemModel, rng: np.random.Generator) -> None:
    """Λ i equals m × b + ℓ n × f evaluated from the field at those currents."""
    for _ in range(20):
        p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.35, 0.0), rng.uniform(-0.1, 0.1)])
        n = _unit(rng)
        i = rng.uniform(-45, 45, 3)
        b, g = navion.field(p, i)
        tau_c, tau, f = effective_torque(n, 5.5e-4, 0.01, b, gradient_five(g))
        np.testing.assert_allclose(allocation_matrix(n, p, navion, 5.5e-4, 0.01) @ i, tau_c, rtol=1e-10, atol=1e-18)
        np.testing.assert_allclose(tau, skew(5.5e-4 * n) @ b)
        np.testing.assert_allclose(f, m_g(5.5e-4 * n) @ gradient_five(g))


def test_cross3_equals_numpy_cross(rng: np.random.Generator) -> None:
    from control.frames import cross3

    for _ in range(100):
        a, b = rng.normal(size=3), rng.normal(size=3)
        np.testing.assert_allclose(cross3(a, b), np.cross(a, b), rtol=1e-15, atol=1e-15)
