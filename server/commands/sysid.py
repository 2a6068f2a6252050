"""``emns sysid``: multisine identification of the torque → tip-angle dynamics (paper Fig.
sysid_beta).

    emns sysid --env water --axis beta --out runs/sysid_water          # on the batch twin
    emns sysid --from-recording rec.csv --out runs/sysid_hw            # recorded data (hardware)
    emns sysid --compare runs/sysid_air runs/sysid_water --out runs/cmp  # overlay earlier outputs
    emns sysid --compare air water --out runs/cmp                      # identify both, overlay

Writes ``params.json``, ``frf.csv`` and ``bode.png`` into ``--out`` (see control/sysid/results.py);
a twin run also keeps its raw ``recording.csv`` (+ ``recording.json``), which
``--from-recording`` re-analyses.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ENVS = ("air", "water")

# CLI flag (argparse dest) → SysidConfig field.
OVERRIDES = {
    "axis": "axis", "realisations": "realisations", "periods": "periods",
    "transient_periods": "transient_periods", "period_s": "period_s", "amplitude_nm": "amplitude_nm",
    "seed": "seed",
}


def register(sub: argparse._SubParsersAction) -> None:
    from server.cli import add_config_arg

    p = sub.add_parser("sysid", help="multisine identification of torque → tip angle (BLA, σ_n, σ_nl, fit)")
    add_config_arg(p)
    p.add_argument("--env", choices=ENVS, default=None, help="twin preset to identify (free wire in air/water)")
    p.add_argument("--axis", choices=("alpha", "beta"), default=None,
                   help="identified tip angle (β ← τ_x, α ← τ_y); default: sysid.axis of the config")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--realisations", type=int, default=None, help="random-phase realisations M")
    p.add_argument("--periods", type=int, default=None, help="periods applied per realisation")
    p.add_argument("--transient-periods", type=int, default=None, help="leading periods dropped")
    p.add_argument("--period-s", type=float, default=None, help="multisine period (s)")
    p.add_argument("--amplitude-nm", type=float, default=None, help="RMS torque of the multisine (N m)")
    p.add_argument("--seed", type=int, default=None, help="seed of the random phases (and of the twin)")
    p.add_argument("--compare", nargs="+", default=None, metavar="DIR_OR_ENV",
                   help="overlay earlier output directories and/or identify these twin presets")
    p.add_argument("--from-recording", type=Path, default=None, metavar="FILE",
                   help="CSV (t_s, tau_cmd_nm, angle_rad, or a trial timeseries.csv) to analyse")
    p.add_argument("--t0-s", type=float, default=None, help="recording: experiment start time (s)")
    p.add_argument("--label", default=None, help="legend label (default: env or file name)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _err(msg: str) -> int:
    print(f"emns sysid: {msg}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from control.config import load_config

    overrides = {field: getattr(args, dest) for dest, field in OVERRIDES.items()
                 if getattr(args, dest) is not None}
    cfg = load_config(args.config, extra={"sysid": overrides} if overrides else None)
    try:
        if args.compare:
            return _compare(args, cfg)
        if args.from_recording is not None:
            params = _from_recording(args, cfg, overrides)
        elif args.env is not None:
            params = _identify_twin(args, cfg, args.env, args.out, args.label or args.env)
        else:
            return _err("say what to identify: --env air|water, --from-recording FILE or --compare ...")
    except TwinUnavailableError as exc:
        return _err(str(exc))
    except ValueError as exc:
        return _err(str(exc))
    except RuntimeError as exc:                   # e.g. the twin left its running state
        return _err(f"the experiment failed: {exc}")
    _print_summary(params, args.out)
    return 0


class TwinUnavailableError(RuntimeError):
    """``control.trials.make_sysid_plant`` (the batch twin runtime) cannot be imported."""


def _analyse(u_all: Any, y_all: Any, sys_cfg: Any, out: Path, label: str, meta: dict[str, Any]
             ) -> dict[str, Any]:
    """Estimation, fit, params.json, frf.csv, bode.png for one experiment (M, periods, N)."""
    from control.sysid.experiment import drop_transients, identify
    from control.sysid.plots import BodeSeries, save_bode
    from control.sysid.results import write_results

    est, fit = identify(drop_transients(u_all, sys_cfg), drop_transients(y_all, sys_cfg), sys_cfg)
    params = write_results(out, est, fit, sys_cfg, u_all[:, -1, :], {"label": label, **meta})
    save_bode(out / "bode.png", [BodeSeries.from_estimate(label, est, fit)],
              title=f"torque → {sys_cfg.axis}: {label}")
    return params


def _identify_twin(args: argparse.Namespace, cfg: Any, env: str, out: Path, label: str) -> dict[str, Any]:
    from control.sysid.experiment import run_experiment, write_recording

    try:
        from control.trials import make_sysid_plant
    except ImportError as exc:
        raise TwinUnavailableError(
            "the batch twin runtime is not available yet (control.trials.make_sysid_plant could not be "
            f"imported: {exc}); identify a recording with --from-recording FILE instead") from exc
    s = cfg.sysid
    try:
        apply_torque = make_sysid_plant(cfg, env, s.axis, s.seed)
    except ModuleNotFoundError as exc:            # parts of the twin not there yet
        raise TwinUnavailableError(
            f"the batch twin runtime is not available yet (building the {env} twin failed: {exc}); "
            "identify a recording with --from-recording FILE instead") from exc
    u_all, y_all = run_experiment(apply_torque, s, progress=not args.no_progress)
    write_recording(out / "recording.csv", u_all, y_all, s)
    return _analyse(u_all, y_all, s, out, label, {"source": "twin", "env": env, "axis": s.axis})


def _from_recording(args: argparse.Namespace, cfg: Any, overrides: dict[str, Any]) -> dict[str, Any]:
    from control.sysid.experiment import load_recording

    u_all, y_all, s = load_recording(args.from_recording, cfg.sysid, overrides, args.t0_s)
    label = args.label or args.env or args.from_recording.stem
    meta = {"source": str(args.from_recording), "env": args.env, "axis": s.axis}
    return _analyse(u_all, y_all, s, args.out, label, meta)


def _compare(args: argparse.Namespace, cfg: Any) -> int:
    from control.sysid.plots import BodeSeries, save_bode
    from control.sysid.results import load_results

    series, table = [], []
    for item in args.compare:
        path = Path(item)
        if path.is_dir() and (path / "params.json").is_file():
            params, frf = load_results(path)
        elif item in ENVS:
            _identify_twin(args, cfg, item, args.out / item, item)
            params, frf = load_results(args.out / item)
        else:
            raise ValueError(f"--compare {item}: neither an identification output directory "
                             f"(params.json, frf.csv) nor a twin preset ({', '.join(ENVS)})")
        label = params.get("label") or path.name
        series.append(BodeSeries(label, frf[:, 0], frf[:, 1] + 1j * frf[:, 2], frf[:, 3], frf[:, 4],
                                 (params["K_rad_per_nm"], params["f0_hz"], params["damping"], params["delay_s"]),
                                 params["bandwidth_hz"]))
        table.append({"label": label, "dir": str(path if path.is_dir() else args.out / item),
                      **{k: params[k] for k in ("K_rad_per_nm", "f0_hz", "damping", "delay_s", "bandwidth_hz",
                                                "sigma_ratio_median")}})
    args.out.mkdir(parents=True, exist_ok=True)
    save_bode(args.out / "bode.png", series, title="torque → tip angle: " + ", ".join(s.label for s in series))
    (args.out / "compare.json").write_text(json.dumps(table, indent=2, default=float))
    for row in table:
        print(json.dumps(row))
    print(f"[sysid] wrote {args.out / 'bode.png'}")
    return 0


def _print_summary(params: dict[str, Any], out: Path) -> None:
    keys = ("K_rad_per_nm", "f0_hz", "damping", "delay_s", "bandwidth_hz", "sigma_ratio_median", "crest_factor")
    print(json.dumps({k: params[k] for k in keys}, indent=2))
    print(f"[sysid] wrote {out / 'params.json'}, {out / 'frf.csv'}, {out / 'bode.png'}")
