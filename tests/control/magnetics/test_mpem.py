"""Field model against independent oracles: finite differences, Maxwell, closed-form dipole."""

from __future__ import annotations

import numpy as np
import pytest

from control.magnetics import CoilSources, MpemModel, gradient_five, gradient_from_five, load_mpem, save_mpem


def _random_points(rng: np.random.Generator, n: int) -> np.ndarray:
    # Workspace in front of the cover (MPEM y < 0.2), away from the sources.
    return np.column_stack([rng.uniform(-0.12, 0.12, n), rng.uniform(-0.35, 0.05, n), rng.uniform(-0.12, 0.12, n)])


def _multipole_model(rng: np.random.Generator, order: int) -> MpemModel:
    coils = []
    for c in range(3):
        pos = np.column_stack([rng.uniform(-0.1, 0.1, 2), rng.uniform(0.25, 0.4, 2), rng.uniform(-0.1, 0.1, 2)])
        dirs = rng.normal(size=(2, 3))
        coeffs = rng.normal(scale=1e-4, size=(2, order)) * (0.3 ** np.arange(order))
        coils.append(CoilSources(f"Coil_{c}", pos, dirs, coeffs))
    return MpemModel(tuple(coils))


def _fd_jacobian(model: MpemModel, p: np.ndarray, h: float = 1e-6) -> np.ndarray:
    out = np.empty((model.n_coils, 3, 3))
    for j in range(3):
        dp = np.zeros(3)
        dp[j] = h
        bp, _ = model.field_gradient_per_amp(p + dp)
        bm, _ = model.field_gradient_per_amp(p - dp)
        out[:, :, j] = (bp - bm) / (2 * h)
    return out


@pytest.mark.parametrize("order", [1, 2, 3])
def test_gradient_matches_finite_differences_and_maxwell(rng: np.random.Generator, order: int) -> None:
    model = _multipole_model(rng, order)
    for p in _random_points(rng, 25):
        _, g = model.field_gradient_per_amp(p)
        fd = _fd_jacobian(model, p)
        scale = np.abs(g).max()
        assert np.abs(fd - g).max() <= 1e-6 * scale
        # div b = trace(G) = 0 and curl b = 0 (G symmetric), from the finite differences themselves.
        assert np.abs(np.trace(fd, axis1=1, axis2=2)).max() <= 1e-6 * scale
        assert np.abs(fd - np.swapaxes(fd, 1, 2)).max() <= 1e-6 * scale


def test_field_is_minus_gradient_of_potential(rng: np.random.Generator) -> None:
    """b = −∇Φ with Φ = Σ B_n r^-(n+1) P_n(u), checked by differentiating Φ numerically."""
    pos, z = np.array([0.01, 0.3, -0.02]), np.array([0.2, 0.9, 0.1])
    z = z / np.linalg.norm(z)
    coeffs = np.array([[-7e-4, 2e-5, -3e-6]])
    model = MpemModel((CoilSources("c", pos[None], z[None], coeffs),))
    legendre = [lambda u: u, lambda u: 0.5 * (3 * u**2 - 1), lambda u: 0.5 * (5 * u**3 - 3 * u)]

    def phi(p: np.ndarray) -> float:
        r = p - pos
        rn = np.linalg.norm(r)
        u = r @ z / rn
        return sum(coeffs[0, k] * rn ** -(k + 2) * legendre[k](u) for k in range(3))

    for p in _random_points(rng, 10):
        h = 1e-6
        grad = np.array([(phi(p + h * e) - phi(p - h * e)) / (2 * h) for e in np.eye(3)])
        b, _ = model.field_gradient_per_amp(p)
        np.testing.assert_allclose(b[0], -grad, rtol=1e-6, atol=1e-12)


def test_dipole_closed_form(navion: MpemModel) -> None:
    """Order 1: b = B1/r³ (3 (r̂·z) r̂ − z), summed over the coil's sources."""
    p = np.array([0.02, -0.1, 0.03])
    b, _ = navion.field_gradient_per_amp(p)
    for c, coil in enumerate(navion.coils):
        expect = np.zeros(3)
        for s, z, bc in zip(coil.positions_m, coil.directions, coil.coeffs[:, 0], strict=True):
            r = p - s
            rn = np.linalg.norm(r)
            rh = r / rn
            expect += bc / rn**3 * (3 * (rh @ z) * rh - z)
        np.testing.assert_allclose(b[c], expect, rtol=1e-12)


def test_actuation_matrix_layout_and_vectorisation(navion: MpemModel, rng: np.random.Generator) -> None:
    pts = _random_points(rng, 7)
    a_all = navion.actuation_matrix(pts)
    assert a_all.shape == (7, 8, 3)
    for k, p in enumerate(pts):
        b, g = navion.field_gradient_per_amp(p)
        np.testing.assert_allclose(a_all[k, :3], b.T)
        np.testing.assert_allclose(a_all[k, 3:], gradient_five(g).T)
        np.testing.assert_allclose(gradient_from_five(gradient_five(g)), g, atol=1e-15)


def test_yaml_roundtrip_with_offset(navion: MpemModel, tmp_path, rng: np.random.Generator) -> None:
    off = CoilSources("Offset", np.array([[0.0, 0.5, 0.0]]), np.array([[0.0, 1.0, 0.0]]), np.array([[2e-6, 1e-7]]))
    model = MpemModel(navion.coils, off, navion.system_name, navion.workspace_m)
    save_mpem(model, tmp_path / "m.yaml")
    back = load_mpem(tmp_path / "m.yaml")
    assert back.offset is not None and back.coil_names == navion.coil_names
    pts = _random_points(rng, 5)
    np.testing.assert_allclose(back.actuation_matrix(pts), model.actuation_matrix(pts), rtol=1e-12)
    i = np.array([10.0, -20.0, 5.0])
    b, g = back.field(pts, np.tile(i, (5, 1)))
    b0, g0 = model.offset_field(pts)
    assert np.abs(b0).max() > 0
    np.testing.assert_allclose(b, np.einsum("nic,nc->ni", model.actuation_matrix(pts)[:, :3], np.tile(i, (5, 1))) + b0)
    assert g.shape == (5, 3, 3) and np.allclose(np.trace(g0, axis1=1, axis2=2), 0, atol=1e-18)


def test_shipped_calibration_scale(navion: MpemModel) -> None:
    """Order of magnitude the data README states: a few mT per coil at 45 A near 437 mm."""
    p = np.array([0.0, -0.237, 0.0])  # 437 mm from the cover
    b_mt = np.linalg.norm(navion.actuation_matrix(p)[:3], axis=0) * 45e3
    assert np.all((b_mt > 2.0) & (b_mt < 10.0))


def test_offset_only_model() -> None:
    """A model with no current-driven coil (only an Offset) evaluates its offset and an empty A."""
    off = CoilSources("Offset", np.array([[0.0, 0.5, 0.0]]), np.array([[0.0, 1.0, 0.0]]), np.array([[2e-6]]))
    model = MpemModel((), off)
    p = np.array([0.0, -0.1, 0.0])
    assert model.actuation_matrix(p).shape == (8, 0)
    b0, _ = model.offset_field(p)
    np.testing.assert_allclose(model.field(p, np.zeros(0))[0], b0)
