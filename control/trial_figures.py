"""Trial figures drawn like the paper's Figs. allocation_limit / max_distance (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def active_intervals(t_s: np.ndarray, active: np.ndarray) -> list[tuple[float, float]]:
    """Contiguous [start, end) intervals where ``active`` holds."""
    out = []
    a = np.asarray(active, dtype=bool)
    if a.size == 0:
        return out
    edges = np.flatnonzero(np.diff(np.r_[0, a.astype(int), 0]))
    dt = float(np.median(np.diff(t_s))) if t_s.size > 1 else 0.01
    for s, e in zip(edges[::2], edges[1::2], strict=True):
        out.append((float(t_s[s]), float(t_s[e - 1] + dt)))
    return out


def shade(ax, intervals: list[tuple[float, float]]) -> None:
    """Grey bands over ``intervals`` (s), full height: one artist for all of them."""
    if not intervals:
        return
    from matplotlib.collections import PolyCollection

    verts = [[(a, 0.0), (b, 0.0), (b, 1.0), (a, 1.0)] for a, b in intervals]
    ax.add_collection(PolyCollection(verts, facecolors="0.85", edgecolors="none", linewidths=0, zorder=0,
                                     transform=ax.get_xaxis_transform()), autolim=False)


def trial_figure(rows: list[dict], spec, path: Path) -> None:
    """Angles vs reference, currents with ±limit and pinv, torque residuals (log), field–dipole angle."""
    # The Agg canvas without pyplot (no global figure manager, no GUI backend lookup) and fixed
    # margins instead of constrained layout (which draws the figure twice to measure it).
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    col = {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0] if k != "state"}
    t = col["t_s"]
    act = col["constraint_active"] > 0.5
    iv = active_intervals(t, act)
    fig = Figure(figsize=(8, 9.5))
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True)
    fig.subplots_adjust(left=0.1, right=0.9, bottom=0.055, top=0.965, hspace=0.12)
    ax = axes[0]
    for name, c in (("alpha", "C0"), ("beta", "C1")):
        ax.plot(t, col[f"{name}_deg"], c, lw=1.2, label=f"{'α' if name == 'alpha' else 'β'}")
        ax.plot(t, col[f"{name}_ref_deg"], c, lw=1.0, ls="--", label=f"{'α' if name == 'alpha' else 'β'}$_{{SP}}$")
    ax.set_ylabel("tip angle (°)")
    ax.legend(ncol=4, fontsize=8, loc="upper right")
    ax.set_title(f"{spec.name}: {spec.controller}, {spec.allocation} allocation, ī = {spec.current_limit_a:g} A")
    ax = axes[1]
    lim = spec.current_limit_a
    for k in range(3):
        ax.plot(t, col[f"i{k}_a"], f"C{k}", lw=1.2, label=f"$i^*_{k}$")
        pv = np.where(np.abs(col[f"i{k}_pinv_a"]) > lim, col[f"i{k}_pinv_a"], np.nan)
        ax.plot(t, pv, f"C{k}", ls=":", lw=1.2)
    ax.axhline(lim, color="k", lw=0.8, ls="--")
    ax.axhline(-lim, color="k", lw=0.8, ls="--")
    ax.set_ylabel("current (A)")
    ax.legend(ncol=3, fontsize=8, loc="upper right", title="dotted: $i_{pinv}$ beyond ī", title_fontsize=7)
    ax = axes[2]
    ax.semilogy(t, np.maximum(col["residual_rel"], 1e-17), "k", lw=1.0, label="allocated")
    clip = np.where(act, col["clip_residual_rel"], np.nan)
    ax.semilogy(t, np.maximum(clip, 1e-17), "C3", ls=":", lw=1.4, label="clipped pinv")
    ax.set_ylabel("rel. torque residual")
    ax.legend(fontsize=8, loc="upper right")
    ax = axes[3]
    ax.plot(t, col["field_dipole_deg"], "C4", lw=1.0)
    ax.set_ylabel("field–dipole angle (°)", color="C4")
    ax2 = ax.twinx()
    bn = np.sqrt(col["b_x_t"] ** 2 + col["b_y_t"] ** 2 + col["b_z_t"] ** 2) * 1e3
    ax2.plot(t, bn, "C5", lw=1.0)
    ax2.set_ylabel("‖b‖ (mT)", color="C5")
    ax.set_xlabel("time (s)")
    for a in axes:
        shade(a, iv)
    fig.savefig(path, dpi=110)
