"""MPEM calibration fit: exact reductions, synthetic recovery, and generalisation on the real Navion plates."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize._numdiff import approx_derivative
from scipy.spatial.transform import Rotation

from control.magnetics import CoilSources, MpemModel, load_mpem
from control.magnetics.calibration import FitResult, fit_mpem
from control.magnetics.fit_problem import (
    jacobian,
    jacobian_varpro,
    make_problem,
    model_from_sources,
    offset_source,
    offset_uniform_t,
    params_from_sources,
    residuals,
    residuals_varpro,
    sources_from_model,
    sources_from_params,
)
from control.magnetics.measurements import (
    Measurements,
    SensorRotations,
    field_disagreement,
    fit_sensor_rotations,
    kabsch,
    load_measurements,
    load_sensor_rotations,
    rms_error_mt,
    row_errors_t,
    save_sensor_rotations,
)

NAVION = Path(__file__).resolve().parents[3] / "config" / "navion"
CSV = NAVION / "field_measurements.csv"
SHIPPED = NAVION / "Navion_2_Calibration_24-02-2020.yaml"
HELD_OUT_MM = 28.8  # the plate the shipped calibration predicts worst
NOISE_T = 0.06e-3  # per component, ≈ the sensors' 0.1 mT resolution


@pytest.fixture(scope="module")
def data() -> Measurements:
    return load_measurements(CSV)


@pytest.fixture(scope="module")
def shipped() -> MpemModel:
    return load_mpem(SHIPPED)


@pytest.fixture(scope="module")
def held_out_fit(data: Measurements, shipped: MpemModel) -> FitResult:
    """Order 1, 3 sources/coil, sensor axes, fitted on the other two plates (its plain_model is the
    same fit without sensor axes)."""
    return fit_mpem(data.select(~data.plate(HELD_OUT_MM)), shipped, order=1, sensor_axes=True)


def _perturbed(model: MpemModel, rng: np.random.Generator) -> MpemModel:
    coils = [
        CoilSources(
            c.name,
            c.positions_m + rng.normal(scale=0.005, size=c.positions_m.shape),
            c.directions + rng.normal(scale=0.05, size=c.directions.shape),
            c.coeffs * (1 + rng.normal(scale=0.05, size=c.coeffs.shape)),
            c.source_names,
        )
        for c in model.coils
    ]
    return MpemModel(tuple(coils), offset_source(np.array([0.05, -0.1, -0.1]) * 1e-3))


def _with_fields(d: Measurements, fields_t: np.ndarray) -> Measurements:
    return Measurements(d.positions_m, d.currents_a, fields_t, d.sensor_ids, d.plate_heights_mm)


# ------------------------------------------------------------------------------ exact pieces


def test_loader_reads_the_navion_csv(data: Measurements) -> None:
    assert data.n_rows == 3267 and data.n_coils == 3
    assert np.allclose(data.plates_mm, [-28.8, 0.0, 28.8])
    assert np.unique(data.sensor_ids).size == 121
    assert data.zero_current.sum() == 363
    with pytest.raises(ValueError, match="no measurement plate"):
        data.plate(10.0)


def test_loader_rejects_missing_columns(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("plate_height_mm,sensor,x,y,z,i0,bx,by\n0,1,0,0,0,1,0,0\n")
    with pytest.raises(ValueError, match=r"missing columns.*bz"):
        load_measurements(bad)


@pytest.mark.parametrize("order", [1, 3])
def test_reduced_residual_is_the_row_cost_and_jacobian_matches(
    data: Measurements, shipped: MpemModel, rng: np.random.Generator, order: int
) -> None:
    tpl = sources_from_model(shipped, order, 3)
    x = params_from_sources(tpl, np.array([0.1, -0.2, 0.05]) * 1e-3)
    if order > 1:
        x[6:-3] += rng.normal(scale=0.3, size=x[6:-3].shape) * (np.arange(x.size - 9) % 8 >= 6)
    sub = data.select(rng.random(data.n_rows) < 0.3)  # points with incomplete command sets too
    problem = make_problem(sub, tpl)
    model = model_from_sources(*sources_from_params(x, tpl))
    e = row_errors_t(model, sub)
    assert problem.rms_mt(residuals(x, problem)) == pytest.approx(np.sqrt(np.mean(np.sum(e**2, 1))) * 1e3, rel=1e-9)
    jn = approx_derivative(lambda z: residuals(z, problem), x, method="3-point")
    assert np.abs(jacobian(x, problem) - jn).max() <= 1e-5 * np.abs(jn).max()


def test_variable_projection_matches_per_sensor_kabsch_and_its_gradient(
    data: Measurements, shipped: MpemModel
) -> None:
    tpl = sources_from_model(shipped, 1, 3)
    x = params_from_sources(tpl, np.zeros(3))
    problem = make_problem(data, tpl)
    r = residuals_varpro(x, problem)
    model = model_from_sources(*sources_from_params(x, tpl))
    rot = fit_sensor_rotations(model, data)
    assert problem.rms_mt(r) == pytest.approx(rms_error_mt(model, data, rot, include_zero_current=True), rel=1e-9)
    # Kaufman's Jacobian is approximate, but its gradient Jᵀr is exact (envelope theorem).
    grad_fd = approx_derivative(lambda z: 0.5 * float(residuals_varpro(z, problem) @ residuals_varpro(z, problem)),
                                x, method="3-point")
    grad = jacobian_varpro(x, problem).T @ r
    assert np.linalg.norm(grad - grad_fd) <= 1e-5 * np.linalg.norm(grad_fd)


def test_packing_keeps_the_field_with_negative_b1_and_higher_orders(rng: np.random.Generator) -> None:
    pos = np.array([[0.01, 0.3, 0.02], [-0.05, 0.35, 0.0]])
    dirs = np.array([[0.2, 0.9, -0.1], [0.0, 1.0, 0.3]])
    c = CoilSources("C0", pos, dirs, np.array([[-2e-5, 3e-6, -4e-7], [1e-5, -2e-6, 5e-7]]))
    model = MpemModel((c,))
    back = model_from_sources(sources_from_model(model, 3), np.zeros(3))
    p = rng.uniform(-0.1, 0.1, size=(30, 3)) + np.array([0.0, -0.1, 0.0])
    assert np.allclose(back.field_gradient_per_amp(p)[0], model.field_gradient_per_amp(p)[0], rtol=1e-12, atol=0)


def test_offset_source_is_uniform_over_the_workspace(rng: np.random.Generator) -> None:
    b0 = np.array([0.03, -0.1, -0.09]) * 1e-3
    dummy = CoilSources("Coil_0", np.array([[0.0, 0.3, 0.0]]), np.array([[0.0, 1.0, 0.0]]), np.zeros((1, 1)))
    off = MpemModel((dummy,), offset_source(b0))
    p = rng.uniform(-0.15, 0.15, size=(50, 3)) + np.array([0.0, -0.1, 0.0])
    b, _ = off.offset_field(p)
    assert np.allclose(b, b0, atol=2e-3 * np.linalg.norm(b0))
    assert np.allclose(offset_uniform_t(off), b0, rtol=1e-12, atol=0)


def test_kabsch_recovers_an_exact_rotation(rng: np.random.Generator) -> None:
    r = Rotation.from_rotvec(rng.normal(scale=0.3, size=3)).as_matrix()
    a = rng.normal(size=(20, 3))
    assert np.allclose(kabsch(a, a @ r.T), r, atol=1e-12)


def test_disagreement_of_a_scaled_model_is_the_scale(shipped: MpemModel) -> None:
    scaled = MpemModel(tuple(CoilSources(c.name, c.positions_m, c.directions, 1.1 * c.coeffs) for c in shipped.coils))
    d = field_disagreement(scaled, shipped)
    for k in ("437mm", "549mm"):
        assert d[k]["axis_rel_b"] == pytest.approx(0.1, rel=1e-9)
        assert d[k]["grid_max_rel_g"] == pytest.approx(0.1, rel=1e-9)
    assert d["437mm"]["mpem_axis_point_m"] == pytest.approx([0.0, 0.2 - 0.437, 0.0])


# -------------------------------------------------------------------------- synthetic recovery


def test_recovers_a_perturbed_model_to_noise_level(data: Measurements, shipped: MpemModel) -> None:
    rng = np.random.default_rng(7)
    truth = _perturbed(shipped, rng)
    b_true, _ = truth.field(data.positions_m, data.currents_a)
    noisy = _with_fields(data, b_true + rng.normal(scale=NOISE_T, size=b_true.shape))
    assert rms_error_mt(shipped, _with_fields(data, b_true)) > 10.0  # far from the start
    fit = fit_mpem(noisy, shipped, order=1)
    noise_rms_mt = np.sqrt(3) * NOISE_T * 1e3
    assert fit.train_rms_mt < 1.25 * noise_rms_mt
    assert rms_error_mt(fit.model, _with_fields(data, b_true)) < 0.1  # field recovered below the noise
    assert field_disagreement(fit.model, truth)["437mm"]["axis_rel_b"] < 0.03


def test_recovers_known_sensor_rotations(data: Measurements, shipped: MpemModel) -> None:
    rng = np.random.default_rng(11)
    truth = _perturbed(shipped, rng)
    ids = np.unique(data.sensor_ids)
    rv = rng.normal(scale=np.radians(4.0) / np.sqrt(3), size=(ids.size, 3))
    rv -= rv.mean(axis=0)  # the fit's gauge: zero mean rotation
    rot = SensorRotations(ids, rv)
    b_true, _ = truth.field(data.positions_m, data.currents_a)
    reading = np.einsum("nij,nj->ni", rot.matrices(data.sensor_ids), b_true)
    noisy = _with_fields(data, reading + rng.normal(scale=NOISE_T, size=reading.shape))
    # Given the true model the closed form is exact up to noise ...
    est = fit_sensor_rotations(truth, noisy)
    assert np.array_equal(est.ids, ids)
    assert np.degrees(np.sqrt(np.mean(np.sum((est.rotvecs - rv) ** 2, 1)))) < 0.2
    # ... and jointly with the model (two plates only) it still finds them.
    fit = fit_mpem(noisy.select(~noisy.plate(HELD_OUT_MM)), shipped, order=1, sensor_axes=True)
    assert fit.sensor_rotations is not None
    err_deg = np.degrees(np.sqrt(np.mean(np.sum((fit.sensor_rotations.rotvecs - rv) ** 2, 1))))
    assert err_deg < 1.0 < 0.5 * rot.rms_angle_deg()
    assert rms_error_mt(fit.model, _with_fields(data, b_true)) < 0.3


# ------------------------------------------------------------------------------- real plates


def test_generalises_to_a_held_out_plate(data: Measurements, shipped: MpemModel, held_out_fit: FitResult) -> None:
    val = data.select(data.plate(HELD_OUT_MM))
    plain = held_out_fit.plain_model
    assert plain is not None
    shipped_mt = rms_error_mt(shipped, val)
    plain_mt = rms_error_mt(plain, val)
    assert shipped_mt == pytest.approx(2.41, abs=0.02)  # the data README's baseline
    assert plain_mt <= 1.4
    assert plain_mt < shipped_mt


def test_sensor_axes_lower_the_held_out_error(data: Measurements, held_out_fit: FitResult) -> None:
    val = data.select(data.plate(HELD_OUT_MM))
    assert held_out_fit.sensor_rotations is not None and held_out_fit.plain_model is not None
    with_axes = rms_error_mt(held_out_fit.model, val, held_out_fit.sensor_rotations)
    assert with_axes <= 1.0
    assert with_axes < rms_error_mt(held_out_fit.plain_model, val)
    assert 2.0 < held_out_fit.sensor_rotations.rms_angle_deg() < 8.0


def test_written_model_loads_with_the_same_field(tmp_path: Path, data: Measurements, held_out_fit: FitResult) -> None:
    from control.magnetics import save_mpem

    path = tmp_path / "fit.yaml"
    save_mpem(held_out_fit.model, path)
    back = load_mpem(path)
    assert back.offset is not None and back.coil_names == held_out_fit.model.coil_names
    assert all(c.positions_m.shape[0] == 3 for c in back.coils)
    b0, g0 = held_out_fit.model.field(data.positions_m, data.currents_a)
    b1, g1 = back.field(data.positions_m, data.currents_a)
    assert np.allclose(b1, b0, rtol=1e-9, atol=1e-12)
    assert np.allclose(g1, g0, rtol=1e-9, atol=1e-10)
    ys = np.concatenate([c.positions_m[:, 1] for c in (*back.coils, back.offset)])
    assert ys.min() >= 0.20 - 1e-9
    assert held_out_fit.sensor_rotations is not None
    save_sensor_rotations(held_out_fit.sensor_rotations, tmp_path / "fit.sensors.csv")
    rot = load_sensor_rotations(tmp_path / "fit.sensors.csv")
    assert np.array_equal(rot.ids, held_out_fit.sensor_rotations.ids)
    assert np.allclose(rot.rotvecs, held_out_fit.sensor_rotations.rotvecs, rtol=1e-8, atol=1e-12)


def test_cli_writes_model_sensors_and_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from server.cli import main

    out = tmp_path / "m.yaml"
    rc = main(["calibrate", str(CSV), "--order", "1", "--out", str(out), "--sensor-axes",
               "--validate-plate", "0", "--max-nfev", "40", "--quiet"])
    assert rc == 0
    report = json.loads((tmp_path / "m.report.json").read_text())
    assert report["validation_rms_mt"] < report["plain_fit_validation_rms_mt"] < report["start_model_validation_rms_mt"]
    assert set(report["disagreement_vs_start"]) == {"437mm", "549mm"}
    assert load_mpem(out).offset is not None
    assert load_sensor_rotations(tmp_path / "m.sensors.csv").ids.size == 121
    assert "valid. RMS" in capsys.readouterr().out
    assert main(["calibrate", str(CSV), "--out", str(out), "--validate-plate", "5", "--quiet"]) == 2
