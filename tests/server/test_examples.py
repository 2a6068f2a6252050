"""Every script in ``examples/`` runs against a real ``emns serve`` and does what its docstring says."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.harness import ROOT, Server

EXAMPLES = ROOT / "examples"


def run(script: str, *args: str, timeout_s: float = 400.0) -> str:
    p = subprocess.run([sys.executable, str(EXAMPLES / script), *args], cwd=ROOT, capture_output=True, text=True,
                       timeout=timeout_s, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 0, f"{script} failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    return p.stdout


def assert_seat_given_back(server: Server) -> None:
    """The script released the seat: the server's claim is gone at once, and the loop's frames
    show no owner (a frame read at once may predate the release: the loop applies it a period
    later and the server's newest frame can lag that)."""
    assert server.health()["operator"]["claimed"] is False
    server.wait_state(lambda f: f["owner"] is None, what="the loop without an owner after the release")


def test_every_example_has_a_docstring_and_a_test() -> None:
    scripts = sorted(p.name for p in EXAMPLES.glob("[0-9][0-9]_*.py"))
    assert scripts, "no examples"
    src = Path(__file__).read_text()
    for name in scripts:
        text = (EXAMPLES / name).read_text()
        assert text.startswith('"""'), f"{name} has no docstring"
        assert f'"{name}"' in src, f"{name} is not run by this test module"


def test_01_scripted_trial(server: Server, tmp_path: Path) -> None:
    out = run("01_scripted_trial.py", "--url", server.url, "--duration-s", "4", "--out", str(tmp_path))
    assert "rmse" in out and "100.0 %" in out
    assert (tmp_path / "figure.png").stat().st_size > 1000


def test_02_live_attitude_sequence(server: Server) -> None:
    out = run("02_live_attitude_sequence.py", "--url", server.url, "--steps", "3", "0", "--settle-s", "2")
    lines = [ln for ln in out.splitlines() if ln.startswith("set-point")]
    assert len(lines) == 2 and all("state running" in ln for ln in lines), out
    assert_seat_given_back(server)


def test_03_identify_and_tune(server: Server) -> None:
    out = run("03_identify_and_tune.py", "--url", server.url, "--period-s", "1", "--realisations", "3",
              "--periods", "3", "--apply", "--revert")
    assert "K_rad_per_nm" in out and "proposal" in out, out
    assert "applied: gains in effect from p" in out and "reverted: gains in effect from config" in out, out
    assert_seat_given_back(server)


def test_04_plot_recording(server: Server, tmp_path: Path) -> None:
    png = tmp_path / "angles.png"
    out = run("04_plot_recording.py", "--url", server.url, "--out", str(png))
    assert "frames from" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("script", ["01_scripted_trial.py", "02_live_attitude_sequence.py",
                                    "03_identify_and_tune.py", "04_plot_recording.py"])
def test_help_runs_without_a_server(script: str) -> None:
    assert "usage" in run(script, "--help", timeout_s=60)
