"""``emns workspace --distance-m D [D ...] --out DIR``: current-limited workspace maps.

For each distance d from the coil cover (the plane ``z_W = d``), on a grid over
``x_W, y_W ∈ ±half-width``, for the tip direction n: (a) the torque realisable in every
direction ⟂ n by pseudoinverse allocation within ±ī, (b) the same when the nullspace may be
used (constrained allocation, exact), (c) the field realisable in every direction (field
alignment).  Writes ``workspace_<d>mm.png`` per distance and ``workspace.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

N_DIRS = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def register(sub: argparse._SubParsersAction) -> None:
    from server.cli import add_config_arg

    p = sub.add_parser("workspace", help="maps of the torque/field realisable within the current limit")
    add_config_arg(p)
    p.add_argument("--distance-m", type=float, nargs="+", default=[0.3, 0.437, 0.549],
                   help="distances from the coil cover (z_W, m)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--n-dir", choices=sorted(N_DIRS), default=None,
                   help="tip direction along a world axis (default: the holder's rest direction e_Hz)")
    p.add_argument("--grid", type=int, default=41, help="grid points per axis (default 41)")
    p.add_argument("--half-width-m", type=float, default=0.1, help="grid half-width in x_W and y_W (m)")
    p.set_defaults(func=run)


def _check(args: argparse.Namespace) -> None:
    if not all(np.isfinite(d) and d > 0.0 for d in args.distance_m):
        raise SystemExit("emns workspace: --distance-m values must be finite and > 0")
    if args.grid < 1 or args.grid > 401:
        raise SystemExit("emns workspace: --grid must be between 1 and 401")
    if not (np.isfinite(args.half_width_m) and args.half_width_m >= 0.0):
        raise SystemExit("emns workspace: --half-width-m must be finite and >= 0")


def _summary(values: np.ndarray, scale: float) -> dict:
    c = tuple(s // 2 for s in values.shape)
    return {
        "centre": float(values[c] * scale),
        "mean": float(values.mean() * scale),
        "min": float(values.min() * scale),
        "max": float(values.max() * scale),
    }


def _figure(path: Path, d_m: float, xs: np.ndarray, ys: np.ndarray, pinv: np.ndarray, exact: np.ndarray,
            field: np.ndarray, n_w: np.ndarray, i_max: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ext = [xs[0] * 1e3, xs[-1] * 1e3, ys[0] * 1e3, ys[-1] * 1e3]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    vmax = float(max(pinv.max(), exact.max())) * 1e6
    vmin = float(min(pinv.min(), exact.min())) * 1e6
    panels = [
        (pinv * 1e6, "(a) pinv: torque, every direction ⊥ n", "µN m", (vmin, vmax)),
        (exact * 1e6, "(b) constrained: torque, every direction ⊥ n", "µN m", (vmin, vmax)),
        (field * 1e3, "(c) field alignment: field, every direction", "mT", (None, None)),
    ]
    for ax, (img, title, unit, (lo, hi)) in zip(axes, panels, strict=True):
        im = ax.imshow(img, origin="lower", extent=ext, vmin=lo, vmax=hi, cmap="viridis", aspect="equal")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x_W (mm)")
        ax.set_ylabel("y_W (mm)")
        fig.colorbar(im, ax=ax, label=unit)
    fig.suptitle(f"Current-limited workspace at {d_m * 1e3:.0f} mm from the coil cover "
                 f"(ī = {i_max:g} A, n_W = [{n_w[0]:.2f}, {n_w[1]:.2f}, {n_w[2]:.2f}])")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from control.config import load_config
    from control.magnetics import load_mpem
    from control.workspace import workspace_maps

    _check(args)
    cfg = load_config(args.config)
    model = load_mpem(cfg.resolve(cfg.magnetics.model_file))
    n_w = np.array(N_DIRS[args.n_dir]) if args.n_dir else cfg.world_from_holder.rotation[:, 2]
    xs = np.linspace(-args.half_width_m, args.half_width_m, args.grid)
    ys = xs.copy()
    i_max = cfg.coils.current_limit_a
    total = len(args.distance_m) * args.grid * args.grid
    with tqdm(total=total, desc="workspace", unit="pt") as bar:
        maps = workspace_maps(model, cfg.mpem_to_world, n_w, np.array(args.distance_m), xs, ys,
                              cfg.tip.m_abs_am2, cfg.tip.lever_m, i_max, progress=bar.update)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    report: dict = {
        "field_model": str(cfg.magnetics.model_file),
        "current_limit_a": i_max,
        "m_abs_am2": cfg.tip.m_abs_am2,
        "lever_m": cfg.tip.lever_m,
        "n_world": [float(v) for v in maps.n_w],
        "x_w_m": xs.tolist(),
        "y_w_m": ys.tolist(),
        "grids_index": "[iy][ix]",
        "distances": [],
    }
    for k, d in enumerate(maps.distances_m):
        png = out / f"workspace_{d * 1e3:.0f}mm.png"
        _figure(png, float(d), xs, ys, maps.pinv_torque_nm[k], maps.exact_torque_nm[k], maps.field_t[k], maps.n_w,
                i_max)
        gain = maps.exact_torque_nm[k] / np.where(maps.pinv_torque_nm[k] > 0, maps.pinv_torque_nm[k], np.nan)
        report["distances"].append({
            "distance_m": float(d),
            "figure": png.name,
            "pinv_torque_unm": (maps.pinv_torque_nm[k] * 1e6).tolist(),
            "constrained_torque_unm": (maps.exact_torque_nm[k] * 1e6).tolist(),
            "field_mt": (maps.field_t[k] * 1e3).tolist(),
            "summary": {
                "pinv_torque_unm": _summary(maps.pinv_torque_nm[k], 1e6),
                "constrained_torque_unm": _summary(maps.exact_torque_nm[k], 1e6),
                "field_mt": _summary(maps.field_t[k], 1e3),
                "constrained_over_pinv_mean": float(np.nanmean(gain)),
            },
        })
        s = report["distances"][-1]["summary"]
        print(f"{d * 1e3:6.0f} mm: torque every dir ⊥ n at centre  pinv {s['pinv_torque_unm']['centre']:.3f} µN m, "
              f"constrained {s['constrained_torque_unm']['centre']:.3f} µN m; "
              f"field every dir {s['field_mt']['centre']:.3f} mT")
    (out / "workspace.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {out / 'workspace.json'} and {len(maps.distances_m)} figure(s)")
    return 0
