"""``emns calibrate MEASUREMENTS.csv --order N --out MODEL.yaml``: fit an MPEM field model to
Hall-sensor measurements (control/magnetics/calibration.py, measurements.py).

Writes ``MODEL.yaml`` (MPEM layout, with the ``Offset`` coil), ``MODEL.report.json`` (train /
validation RMS per plate, the start model's errors, the disagreement with the start model at the
paper's working distances) and, with ``--sensor-axes``, ``MODEL.sensors.csv`` (``sensor, rx, ry, rz``).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    from server.cli import add_config_arg

    p = sub.add_parser("calibrate", help="fit an MPEM field model to field measurements")
    add_config_arg(p)
    p.add_argument("measurements", type=Path, help="field-measurement CSV (config/navion/README.md layout)")
    p.add_argument("--order", type=int, default=1, choices=[1, 2, 3],
                   help="multipole order: 1 dipole, 2 +quadrupole, 3 +octopole")
    p.add_argument("--out", type=Path, required=True, help="output MPEM YAML")
    p.add_argument("--start", type=Path, default=None,
                   help="start model (default: the configured magnetics.model_file)")
    p.add_argument("--sources-per-coil", type=int, default=3)
    p.add_argument("--sensor-axes", action="store_true",
                   help="estimate a rotation per Hall sensor jointly with the model")
    p.add_argument("--validate-plate", type=float, default=None, metavar="H",
                   help="hold the plate at height H mm out of the fit and report the error on it")
    p.add_argument("--cross-validate", action="store_true",
                   help="also fit leave-one-plate-out for every plate and record the held-out errors")
    p.add_argument("--frame", action="store_true",
                   help="fit a rigid measurement-frame correction first (folded into the sources)")
    p.add_argument("--max-nfev", type=int, default=100, help="residual evaluations of the main fit")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _progress(desc: str, quiet: bool):
    if quiet:
        return None, None
    from tqdm import tqdm

    bar = tqdm(desc=desc, unit="eval", file=sys.stderr, dynamic_ncols=True)

    def cb(n: int, rms_mt: float) -> None:
        bar.update(1)
        bar.set_postfix_str(f"rms {rms_mt:.3f} mT", refresh=False)

    return bar, cb


def _fit(train, start, args, desc: str):
    from control.magnetics.calibration import fit_mpem

    bar, cb = _progress(desc, args.quiet)
    try:
        return fit_mpem(
            train, start, args.order, sources_per_coil=args.sources_per_coil, sensor_axes=args.sensor_axes,
            fit_frame_correction=args.frame, max_nfev=args.max_nfev, progress=cb,
        )
    finally:
        if bar is not None:
            bar.close()


def _command_line(args: argparse.Namespace) -> str:
    parts = ["emns", "calibrate", str(args.measurements), "--order", str(args.order), "--out", str(args.out)]
    if args.start is not None:
        parts += ["--start", str(args.start)]
    if args.sources_per_coil != 3:
        parts += ["--sources-per-coil", str(args.sources_per_coil)]
    if args.sensor_axes:
        parts.append("--sensor-axes")
    if args.validate_plate is not None:
        parts += ["--validate-plate", f"{args.validate_plate:g}"]
    if args.cross_validate:
        parts.append("--cross-validate")
    if args.frame:
        parts.append("--frame")
    if args.max_nfev != 100:
        parts += ["--max-nfev", str(args.max_nfev)]
    for c in args.config:
        parts += ["--config", str(c)]
    return " ".join(shlex.quote(p) for p in parts)


def _rel(p: Path | str) -> str:
    """A path relative to the working directory where it lies below it (reports stay portable)."""
    try:
        return str(Path(p).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def _r(x: float) -> float:
    return round(float(x), 4)


def run(args: argparse.Namespace) -> int:
    from control.config import load_config
    from control.magnetics import load_mpem, save_mpem
    from control.magnetics.calibration import fit_frame, fold_frame
    from control.magnetics.fit_problem import offset_uniform_t
    from control.magnetics.measurements import (
        field_disagreement,
        load_measurements,
        rms_by_plate_mt,
        rms_error_mt,
        save_sensor_rotations,
    )

    cfg = load_config(args.config)
    start_path = args.start if args.start is not None else cfg.resolve(cfg.magnetics.model_file)
    start = load_mpem(start_path)
    try:
        data = load_measurements(args.measurements)
        if data.n_coils != start.n_coils:
            raise ValueError(f"{args.measurements} has {data.n_coils} currents, {start_path} {start.n_coils} coils")
        if args.validate_plate is not None:
            held = data.plate(args.validate_plate)  # names the plates there are
            if held.all():
                raise ValueError("--validate-plate would leave no plate to fit on")
            train, val = data.select(~held), data.select(held)
        else:
            train, val = data, None
    except (ValueError, OSError) as exc:
        print(f"emns calibrate: {exc}", file=sys.stderr)
        return 2

    res = _fit(train, start, args, "calibrate")
    model, rot = res.model, res.sensor_rotations
    out: Path = args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    save_mpem(model, out)
    stem = out.with_suffix("")
    if rot is not None:
        save_sensor_rotations(rot, f"{stem}.sensors.csv")

    report: dict = {
        "command": _command_line(args),
        "measurements": _rel(args.measurements),
        "start_model": _rel(start_path),
        "order": args.order,
        "sources_per_coil": args.sources_per_coil,
        "sensor_axes": bool(args.sensor_axes),
        "validate_plate_mm": args.validate_plate,
        "train_plates_mm": [float(h) for h in train.plates_mm],
        "rms_definition": "RMS over rows with nonzero currents of the error-vector norm, mT",
        "fit_time_s": _r(res.time_s),
        "n_evaluations": res.n_evaluations,
        "solver_message": res.message,
        "frame_correction": {
            "fitted": bool(args.frame),
            "translation_mm": [_r(v * 1e3) for v in res.frame_translation_m],
            "rotation_deg": [_r(np.degrees(v)) for v in res.frame_rotvec],
            "note": "plate-stack shift/rotation fitted with the start sources fixed, folded into the sources",
        },
        "offset_uniform_mt": [_r(v * 1e3) for v in offset_uniform_t(model)],
        "train_rms_mt": _r(res.train_rms_mt),
        "train_rms_by_plate_mt": {k: _r(v) for k, v in rms_by_plate_mt(model, train, rot).items()},
        "start_model_train_rms_mt": _r(rms_error_mt(start, train)),
    }
    if rot is not None:
        report["sensor_rotation_rms_deg"] = _r(rot.rms_angle_deg())
        report["train_rms_without_sensor_axes_applied_mt"] = _r(rms_error_mt(model, train))
        if res.plain_model is not None:
            report["plain_fit_train_rms_mt"] = _r(rms_error_mt(res.plain_model, train))
    if val is not None:
        report["validation_rms_mt"] = _r(rms_error_mt(model, val, rot))
        report["start_model_validation_rms_mt"] = _r(rms_error_mt(start, val))
        if rot is not None:
            report["validation_rms_without_sensor_axes_applied_mt"] = _r(rms_error_mt(model, val))
            if res.plain_model is not None:
                report["plain_fit_validation_rms_mt"] = _r(rms_error_mt(res.plain_model, val))
    report["start_model_rms_by_plate_mt"] = {k: _r(v) for k, v in rms_by_plate_mt(start, data).items()}
    t_m, rv, b0 = fit_frame(start, train)
    shifted = fold_frame(start, t_m, rv, b0)
    report["start_model_best_rigid_shift"] = {
        "translation_mm": [_r(v * 1e3) for v in t_m],
        "rotation_deg": [_r(np.degrees(v)) for v in rv],
        "train_rms_mt": _r(rms_error_mt(shifted, train)),
        **({"validation_rms_mt": _r(rms_error_mt(shifted, val))} if val is not None else {}),
        "note": "the start model's error once the plates may move rigidly (diagnostic, not used by the fit)",
    }
    report["disagreement_vs_start"] = {
        k: {kk: ([_r(x) for x in vv] if isinstance(vv, list) else _r(vv)) for kk, vv in v.items()}
        for k, v in field_disagreement(model, start, mpem_to_world=cfg.mpem_to_world).items()
    }
    if args.cross_validate:
        cv = {}
        for h in data.plates_mm:
            held = data.plate(h)
            tr, va = data.select(~held), data.select(held)
            r = _fit(tr, start, args, f"hold out {h:+g} mm")
            entry = {
                "train_rms_mt": _r(r.train_rms_mt),
                "validation_rms_mt": _r(rms_error_mt(r.model, va, r.sensor_rotations)),
                "start_model_validation_rms_mt": _r(rms_error_mt(start, va)),
                "fit_time_s": _r(r.time_s),
            }
            if r.plain_model is not None:
                entry["plain_fit_validation_rms_mt"] = _r(rms_error_mt(r.plain_model, va))
            cv[f"{h:g}"] = entry
        report["leave_one_plate_out"] = cv
    Path(f"{stem}.report.json").write_text(json.dumps(report, indent=2) + "\n")

    print(f"model        {out}" + (f"  (+ {stem}.sensors.csv)" if rot is not None else ""))
    print(f"report       {stem}.report.json")
    print(f"fit          {res.time_s:.1f} s, {res.n_evaluations} evaluations, plates {report['train_plates_mm']}")
    if args.frame:
        fc = report["frame_correction"]
        print(f"frame        shift {fc['translation_mm']} mm, rotation {fc['rotation_deg']} deg (folded in)")
    sh = report["start_model_best_rigid_shift"]
    print(f"start model  rigidly shifted by {sh['translation_mm']} mm: train {sh['train_rms_mt']:.3f} mT")
    print(f"train RMS    {res.train_rms_mt:.3f} mT  (start model {report['start_model_train_rms_mt']:.3f} mT)")
    for k, v in report["train_rms_by_plate_mt"].items():
        print(f"  plate {k:>6} mm  {v:.3f} mT")
    if rot is not None:
        print(f"sensor axes  {rot.rms_angle_deg():.2f} deg RMS rotation over {rot.ids.size} sensors")
    if val is not None:
        line = f"valid. RMS   {report['validation_rms_mt']:.3f} mT on plate {args.validate_plate:g} mm"
        if "plain_fit_validation_rms_mt" in report:
            line += f"  (without sensor axes {report['plain_fit_validation_rms_mt']:.3f} mT)"
        print(line + f"  (start model {report['start_model_validation_rms_mt']:.3f} mT)")
    if args.cross_validate:
        for k, v in report["leave_one_plate_out"].items():
            plain = v.get("plain_fit_validation_rms_mt")
            extra = f", without sensor axes {plain:.3f}" if plain is not None else ""
            print(f"  hold out {k:>6} mm: validation {v['validation_rms_mt']:.3f} mT{extra} "
                  f"(start {v['start_model_validation_rms_mt']:.3f})")
    for k, v in report["disagreement_vs_start"].items():
        print(f"vs start @{k}: |ΔA_b|/|A_b| axis {v['axis_rel_b']:.3f}, grid mean {v['grid_mean_rel_b']:.3f} "
              f"max {v['grid_max_rel_b']:.3f};  |ΔA_g|/|A_g| axis {v['axis_rel_g']:.3f}")
    return 0
