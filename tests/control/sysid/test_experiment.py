"""Experiment runner, recordings and the ``emns sysid`` command (round trips on known plants)."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from control.sysid.experiment import (
    excitation,
    load_recording,
    run_experiment,
    run_identification,
    write_recording,
)
from control.sysid.multisine import SysidConfig, multisine_realisations
from server.cli import main
from tests.control.sysid.plants import AIR, WATER, second_order_delay_plant

QUICK = {"realisations": 4, "periods": 4, "transient_periods": 1}


def test_runner_applies_each_realisation_for_all_periods_and_drops_transients() -> None:
    cfg = SysidConfig(period_s=1.0, operating_point_nm=2e-9, **QUICK)
    calls: list[np.ndarray] = []

    def echo(u: np.ndarray) -> np.ndarray:
        calls.append(u.copy())
        return 2.0 * u

    u, y = run_identification(echo, cfg, progress=False)
    assert u.shape == y.shape == (4, 3, 100)
    assert len(calls) == 4 and all(c.shape == (400,) for c in calls)
    one = multisine_realisations(cfg) + 2e-9
    for m in range(4):
        np.testing.assert_allclose(calls[m], np.tile(one[m], 4))
        np.testing.assert_allclose(u[m], np.tile(one[m], (3, 1)))
    np.testing.assert_allclose(y, 2.0 * u)


def test_runner_rejects_a_plant_returning_the_wrong_length() -> None:
    cfg = SysidConfig(period_s=1.0, **QUICK)
    with pytest.raises(ValueError, match="shape"):
        run_experiment(lambda u: u[:-1], cfg, progress=False)
    with pytest.raises(ValueError, match="non-finite"):
        run_experiment(lambda u: u * np.nan, cfg, progress=False)


def test_recording_round_trip_is_exact(tmp_path: Path) -> None:
    cfg = SysidConfig(period_s=2.0, seed=4, **QUICK)
    u_all = excitation(cfg)
    y_all = second_order_delay_plant(**WATER, dt_s=cfg.dt_s, noise_rad=1e-3, seed=1)(u_all.ravel())
    write_recording(tmp_path / "rec.csv", u_all, y_all.reshape(u_all.shape), cfg)
    u2, y2, cfg2 = load_recording(tmp_path / "rec.csv", SysidConfig())
    assert cfg2 == cfg
    np.testing.assert_allclose(u2, u_all, rtol=1e-8)
    np.testing.assert_allclose(y2, y_all.reshape(u_all.shape), rtol=1e-8)


def _params(out: Path) -> dict:
    return json.loads((out / "params.json").read_text())


def test_cli_from_recording_recovers_the_known_plant(tmp_path: Path) -> None:
    cfg = SysidConfig(seed=2)                             # the paper's full 10 × 10 layout
    u_all = excitation(cfg)
    apply = second_order_delay_plant(**AIR, dt_s=cfg.dt_s, noise_rad=1e-3, seed=3)
    y_all = np.stack([apply(u.ravel()).reshape(u.shape) for u in u_all])
    write_recording(tmp_path / "air.csv", u_all, y_all, cfg)
    out = tmp_path / "out_air"
    assert main(["sysid", "--from-recording", str(tmp_path / "air.csv"), "--out", str(out), "--no-progress"]) == 0
    p = _params(out)
    assert p["K_rad_per_nm"] == pytest.approx(AIR["k"], rel=0.05)
    assert p["f0_hz"] == pytest.approx(AIR["f0_hz"], rel=0.05)
    assert p["damping"] == pytest.approx(AIR["damping"], rel=0.05)
    assert p["delay_zoh_corrected_s"] == pytest.approx(AIR["delay_s"], rel=0.05)
    assert p["delay_s"] - p["delay_zoh_corrected_s"] == pytest.approx(0.005)
    assert p["sigma_ratio_median"] < 1.5
    for key in ("K_rad_per_nm_se", "f0_hz_se", "damping_se", "delay_s_se", "bandwidth_hz_se"):
        assert 0 < p[key] < np.inf
    assert 2.0 < p["crest_factor"] < 5.0 and len(p["crest_factors"]) == 10
    assert p["config"]["seed"] == 2 and p["n_lines"] == 100
    with (out / "frf.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["freq_hz", "g_bla_re", "g_bla_im", "sigma_n", "sigma_nl"] and len(rows) == 101
    assert float(rows[1][0]) == pytest.approx(0.1)
    assert (out / "bode.png").stat().st_size > 10_000


def _trial_timeseries(path: Path, cfg: SysidConfig, axis: str, t0_s: float) -> None:
    """A trial-style timeseries.csv: t_s, tau_x_nm, tau_y_nm, alpha_deg, beta_deg, state; the
    multisine on the driving torque of ``axis`` starts at t0_s after a rest lead-in."""
    u_all = excitation(cfg)
    lead = round(t0_s / cfg.dt_s)
    u_seq = np.concatenate([np.zeros(lead), u_all.ravel()])
    ang = np.degrees(second_order_delay_plant(**WATER, dt_s=cfg.dt_s, noise_rad=1e-3, seed=9)(u_seq))
    other = np.zeros_like(u_seq)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "alpha_deg", "beta_deg", "tau_x_nm", "tau_y_nm", "state"])
        for i in range(u_seq.size):
            alpha, beta = (ang[i], other[i]) if axis == "alpha" else (other[i], ang[i])
            tx, ty = (other[i], u_seq[i]) if axis == "alpha" else (u_seq[i], other[i])
            w.writerow([f"{i * cfg.dt_s:.4f}", alpha, beta, tx, ty, "running"])


@pytest.mark.parametrize("axis", ["alpha", "beta"])
def test_cli_reads_a_trial_timeseries_with_header_args(tmp_path: Path, axis: str) -> None:
    cfg = SysidConfig(period_s=5.0, **QUICK)
    _trial_timeseries(tmp_path / "timeseries.csv", cfg, axis, t0_s=3.0)
    out = tmp_path / f"out_{axis}"
    rc = main(["sysid", "--from-recording", str(tmp_path / "timeseries.csv"), "--axis", axis, "--out", str(out),
               "--period-s", "5", "--realisations", "4", "--periods", "4", "--transient-periods", "1",
               "--t0-s", "3.0", "--no-progress", "--label", "water"])
    assert rc == 0
    p = _params(out)
    assert p["axis"] == axis and p["label"] == "water"
    assert p["K_rad_per_nm"] == pytest.approx(WATER["k"], rel=0.05)
    assert p["f0_hz"] == pytest.approx(WATER["f0_hz"], rel=0.05)
    assert p["damping"] == pytest.approx(WATER["damping"], rel=0.05)
    assert p["delay_zoh_corrected_s"] == pytest.approx(WATER["delay_s"], rel=0.05)


def test_cli_reads_the_layout_from_a_csv_header(tmp_path: Path) -> None:
    cfg = SysidConfig(period_s=5.0, **QUICK)
    u_all = excitation(cfg)
    y = second_order_delay_plant(**WATER, dt_s=cfg.dt_s, noise_rad=1e-3, seed=2)(u_all.ravel())
    rec = tmp_path / "hw.csv"
    with rec.open("w") as fh:
        fh.write("# period_s: 5.0\n# realisations: 4\n# periods: 4\n# transient_periods: 1\n")
        fh.write("t_s,tau_cmd_nm,angle_rad\n")
        for i, (a, b) in enumerate(zip(u_all.ravel(), y, strict=True)):
            fh.write(f"{i * 0.01:.3f},{a:.9e},{b:.9e}\n")
    assert main(["sysid", "--from-recording", str(rec), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    assert _params(tmp_path / "o")["f0_hz"] == pytest.approx(WATER["f0_hz"], rel=0.05)


def test_cli_rejects_a_recording_whose_layout_does_not_match(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture) -> None:
    cfg = SysidConfig(period_s=2.0, **QUICK)
    u_all = excitation(cfg)
    write_recording(tmp_path / "rec.csv", u_all, 0.5 * u_all, cfg)
    (tmp_path / "rec.json").unlink()                      # no sidecar: defaults need 10 × 10 × 1000
    assert main(["sysid", "--from-recording", str(tmp_path / "rec.csv"), "--out", str(tmp_path / "o")]) == 2
    assert "are needed" in capsys.readouterr().err
    # Right length, wrong period: the power is off the configured lines.
    rc = main(["sysid", "--from-recording", str(tmp_path / "rec.csv"), "--out", str(tmp_path / "o"),
               "--period-s", "4", "--realisations", "2", "--periods", "4", "--transient-periods", "1"])
    assert rc == 2 and "not match" in capsys.readouterr().err


def test_cli_compare_overlays_earlier_outputs(tmp_path: Path) -> None:
    cfg = SysidConfig(**QUICK)
    for name, plant in (("air", AIR), ("water", WATER)):
        u_all = excitation(cfg)
        y = second_order_delay_plant(**plant, dt_s=cfg.dt_s, noise_rad=1e-3, seed=1)(u_all.ravel())
        write_recording(tmp_path / f"{name}.csv", u_all, y.reshape(u_all.shape), cfg)
        assert main(["sysid", "--from-recording", str(tmp_path / f"{name}.csv"), "--label", name,
                     "--out", str(tmp_path / name), "--no-progress"]) == 0
    out = tmp_path / "cmp"
    assert main(["sysid", "--compare", str(tmp_path / "air"), str(tmp_path / "water"), "--out", str(out)]) == 0
    table = json.loads((out / "compare.json").read_text())
    assert [row["label"] for row in table] == ["air", "water"]
    assert table[0]["f0_hz"] == pytest.approx(AIR["f0_hz"], rel=0.05)
    assert table[1]["damping"] == pytest.approx(WATER["damping"], rel=0.05)
    assert (out / "bode.png").stat().st_size > 10_000
    assert main(["sysid", "--compare", str(tmp_path / "nowhere"), "--out", str(out)]) == 2


def test_cli_twin_path_reports_a_missing_runtime(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setitem(sys.modules, "control.trials", None)   # makes the import fail
    assert main(["sysid", "--env", "water", "--out", str(tmp_path / "o")]) == 2
    assert "batch twin runtime is not available" in capsys.readouterr().err
    assert main(["sysid", "--out", str(tmp_path / "o")]) == 2
