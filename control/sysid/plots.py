"""Bode figure of identified frequency responses in the style of the paper's Fig. sysid_beta.

Magnitude (dB re 1 rad/(N m)) and phase (deg) against frequency (log axis): BLA crosses,
σ̂_nl dots and σ̂_n plus signs in the magnitude panel, the fitted model as solid lines, the
−3 dB bandwidths (relative to the static gain) as dashed vertical lines.  Several experiments
(e.g. air and water) overlay in one figure, one colour each.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

from control.sysid.estimate import FrfEstimate
from control.sysid.fit import ModelFit, model_frf


@dataclass(frozen=True)
class BodeSeries:
    """One experiment to draw: the nonparametric estimate and (optionally) its fitted model
    ``(K, f0_hz, D, T_d_s)`` with its bandwidth."""

    label: str
    freq_hz: np.ndarray
    g_bla: np.ndarray
    sigma_n: np.ndarray
    sigma_nl: np.ndarray
    model: tuple[float, float, float, float] | None = None
    bandwidth_hz: float | None = None

    @classmethod
    def from_estimate(cls, label: str, est: FrfEstimate, fit: ModelFit | None) -> BodeSeries:
        return cls(label, est.freq_hz, est.g_bla, est.sigma_n, est.sigma_nl,
                   None if fit is None else (fit.k_rad_per_nm, fit.f0_hz, fit.damping, fit.delay_s),
                   None if fit is None else fit.bandwidth_hz)


def _db(x: np.ndarray) -> np.ndarray:
    return 20.0 * np.log10(np.maximum(np.abs(x), 1e-300))


def _phase_deg(g: np.ndarray) -> np.ndarray:
    ph = np.unwrap(np.angle(g))
    return np.degrees(ph - 2.0 * np.pi * np.round(ph[0] / (2.0 * np.pi)))


def bode_figure(series: Sequence[BodeSeries], title: str | None = None) -> plt.Figure:
    """The figure (magnitude above phase) for one or more experiments."""
    if not series:
        raise ValueError("bode_figure needs at least one experiment")
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(7.0, 6.0), constrained_layout=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    handles = []
    for i, s in enumerate(series):
        c = colours[i % len(colours)]
        ax_m.semilogx(s.freq_hz, _db(s.g_bla), "x", color=c, ms=5, mew=1.0)
        ax_m.semilogx(s.freq_hz, _db(s.sigma_nl), ".", color=c, ms=4)
        ax_m.semilogx(s.freq_hz, _db(s.sigma_n), "+", color=c, ms=5, mew=0.8)
        ax_p.semilogx(s.freq_hz, _phase_deg(s.g_bla), "x", color=c, ms=5, mew=1.0)
        label = s.label
        if s.model is not None:
            k, f0, d, td = s.model
            f = np.geomspace(s.freq_hz[0], s.freq_hz[-1], 800)
            g = model_frf(f, k, f0, d, td)
            ph = _phase_deg(g)
            # Align the model's phase branch with the data at the lowest line.
            ph0 = _phase_deg(s.g_bla)[0]
            ph += 360.0 * np.round((ph0 - np.degrees(np.angle(model_frf(s.freq_hz[:1], k, f0, d, td)))[0]) / 360.0)
            ax_m.semilogx(f, _db(g), "-", color=c, lw=1.4)
            ax_p.semilogx(f, ph, "-", color=c, lw=1.4)
            label += (f": K = {k:.3g} rad/(N m), f0 = {f0:.2f} Hz, D = {d:.3f}, "
                      f"T_d = {1e3 * td:.0f} ms")
        if s.bandwidth_hz is not None:
            for ax in (ax_m, ax_p):
                ax.axvline(s.bandwidth_hz, color=c, ls="--", lw=1.0)
            label += f", f_-3dB = {s.bandwidth_hz:.2f} Hz"
        handles.append(Line2D([], [], color=c, lw=1.4, label=label))
    markers = [
        Line2D([], [], color="k", marker="x", ls="", label="BLA"),
        Line2D([], [], color="k", marker=".", ls="", label=r"$\hat\sigma_{nl}$ (total)"),
        Line2D([], [], color="k", marker="+", ls="", label=r"$\hat\sigma_{n}$ (noise)"),
        Line2D([], [], color="k", ls="-", label="model fit"),
        Line2D([], [], color="k", ls="--", label="−3 dB bandwidth"),
    ]
    ax_m.legend(handles=markers, loc="lower left", fontsize=7, ncol=2)
    ax_p.legend(handles=handles, loc="lower left", fontsize=6.5)
    ax_m.set_ylabel("magnitude (dB re 1 rad/(N m))")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (Hz)")
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    if title:
        ax_m.set_title(title)
    return fig


def save_bode(path: Path, series: Sequence[BodeSeries], title: str | None = None) -> Path:
    """Draw and write ``path`` (PNG); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = bode_figure(series, title)
    try:
        fig.savefig(path, dpi=140)
    finally:
        plt.close(fig)
    return path
