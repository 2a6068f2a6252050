"""The telemetry section of ``Runtime.step``: this period's typed frame (docs/architecture.md §7.4).

Everything here reads what the earlier sections handed on; nothing changes the loop's state.
Vectors become tuples of Python floats once (``tolist``), the frame types are in
``control.telemetry``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from control.frame_diagnostics import angle_deg, current_diagnostics
from control.frames import angles_from_n, body_rotation
from control.headroom import HEADROOM_RATE_HZ, headroom_at_pose
from control.magnetics.wrench import allocation_from_actuation
from control.telemetry import (
    AdvancerTelemetry,
    AllocationTelemetry,
    ControllerTelemetry,
    CurrentsTelemetry,
    EventTelemetry,
    FaultTelemetry,
    FieldTelemetry,
    HeadroomTelemetry,
    OperatorTelemetry,
    ReferenceTelemetry,
    ThermalTelemetry,
    TipTelemetry,
    TorqueTelemetry,
    TruthTelemetry,
)

if TYPE_CHECKING:
    from control.loop_state import Allocation, Control, Estimate, Reading, Safety, Track, Written
    from control.runtime import Runtime

_DEG = 180.0 / math.pi


def _info_value(v: Any) -> float | list[float]:
    if isinstance(v, np.ndarray):
        return v.ravel().tolist()
    return float(v)


def _faults(rt: Runtime) -> tuple[FaultTelemetry, ...]:
    sup = rt.supervisor
    if not sup.faults and sup.estop_event is None:
        return ()
    out = [FaultTelemetry(f.code, f.message, round(f.t_s, 4)) for f in sup.faults]
    if sup.estop_event is not None:
        e = sup.estop_event
        out.insert(0, FaultTelemetry(e.code, e.message, round(e.t_s, 4)))
    return tuple(out)


def _events(rt: Runtime) -> tuple[EventTelemetry, ...]:
    """The last five events, rebuilt only when one was added (the deque keeps the newest alive,
    so its identity marks a change)."""
    ev, lp = rt.events, rt.loop
    n = len(ev)
    key = (n, id(ev[-1]) if n else 0)
    if key != lp.events_key:
        lp.events_key = key
        lp.events_frame = tuple(EventTelemetry(e["t"], e["code"], e["message"])
                                for e in (ev[k] for k in range(max(0, n - 5), n)))
    return lp.events_frame


def _sig(v: list[float], digits: int = 6) -> tuple[float, ...]:
    return tuple(float(f"{x:.{digits}g}") for x in v)


def _headroom(rt: Runtime, t: float, es: Estimate, al: Allocation, i_cmd: np.ndarray,
              limit_a: float) -> HeadroomTelemetry | None:
    """The newest torque headroom, carried by every frame (a client that sees only some frames
    still sees it at the full rate); None without a pose.  At HEADROOM_RATE_HZ this period's
    pose, Λ and written currents are kept for ``headroom_due``, which the runner calls after the
    period in slack time (the 36 LPs cost ~250 µs: they were the telemetry section's p99), else
    the next ``step`` before its sections; the frame after carries it."""
    lp = rt.loop
    if not es.have_pose:
        lp.headroom = lp.headroom_due = None
    elif lp.headroom_due is None and (lp.headroom is None or
                                      t - lp.headroom.t_s >= 1.0 / HEADROOM_RATE_HZ - 0.5 * rt.period_s):
        lp.headroom_due = (t, es.alpha_rad, es.beta_rad, es.p_w_m, es.n_w, al.lam, i_cmd.copy(), limit_a)
    return lp.headroom


def headroom_due(rt: Runtime) -> bool:
    """Compute the headroom a period left due (at its pose and written currents); False if none."""
    lp = rt.loop
    due = lp.headroom_due
    if due is None:
        return False
    lp.headroom_due = None
    t, alpha, beta, p_w_m, n_w, lam, i_cmd, limit_a = due
    r_wb = body_rotation(alpha, beta, rt.pose.r_wh)
    if lam is None:  # idle: the allocate section did not evaluate the model; the operator still sees it
        w2m, tip = rt.cfg.mpem_to_world.inverse(), rt.cfg.tip
        a_mat = rt.actuation.actuation_matrix(w2m.apply(p_w_m))
        lam = allocation_from_actuation(a_mat, w2m.apply_vector(n_w), tip.m_abs_am2, tip.lever_m)
    hr = headroom_at_pose(lam, r_wb, rt.cfg.mpem_to_world.rotation, limit_a, i_cmd)
    lp.headroom = HeadroomTelemetry(t, tuple(tuple(round(x, 6) for x in d) for d in hr.directions.tolist()),
                                    _sig(hr.torque_max_nm.tolist()), _sig(hr.torque_max_pinv_nm.tolist()),
                                    tuple(round(x, 4) for x in hr.coil_margin_a.tolist()))
    return True


def build_frame_body(rt: Runtime, t: float, rd: Reading, tr: Track, es: Estimate, ct: Control, al: Allocation,
                     sf: Safety, wr: Written) -> dict[str, Any]:
    """Every field of the frame but ``timing`` (the runtime adds it when the period closes)."""
    sup, cfg, ctl, op, lp = rt.supervisor, rt.cfg, rt.controllers, rt.operator, rt.loop
    i_cmd = wr.currents_a
    n_coils = i_cmd.shape[0]
    limit = float(sup.limit_a().min())
    res, out = al.result, ct.out
    i_pinv = res.currents_pinv_a if res is not None else np.zeros(n_coils)
    residual = res.residual_rel if res is not None else 0.0
    n_w = es.n_w.tolist()
    if al.a_mat is not None:
        d = current_diagnostics(al.a_mat, al.lam, i_cmd, i_pinv, al.tau_m_nm, al.n_m,
                                cfg.tip.m_abs_am2, rt.cfg.coils.current_limit_a)
        b_w = tuple(cfg.mpem_to_world.apply_vector(d.b_m_t).tolist())
        g5 = tuple(d.g5_m_t_per_m.tolist())
        clip_res, ratio = d.clip_residual_rel, d.force_moment_ratio
    else:
        b_w, g5, clip_res, ratio = (0.0, 0.0, 0.0), (0.0,) * 5, 0.0, 0.0
    meas = tr.meas
    have, age = es.have_pose, es.pose_age_s
    pose_loss_s = cfg.safety.pose_loss_ms * 1e-3
    tip = TipTelemetry(
        p_w_m=tuple(es.p_w_m.tolist()), n_w=tuple(n_w),
        alpha_deg=es.alpha_rad * _DEG if have else None, beta_deg=es.beta_rad * _DEG if have else None,
        valid=bool(have and age <= pose_loss_s and (meas is None or meas.valid)),
        age_ms=age * 1e3 if math.isfinite(age) else None,
        reason="" if meas is None or meas.valid else meas.reason,
        reprojection_px=float(meas.reprojection_px) if meas is not None else None,
        meas_alpha_deg=lp.meas_angles_rad[0] * _DEG, meas_beta_deg=lp.meas_angles_rad[1] * _DEG,
        meas_t_s=rt.pose.last_valid_capture_s if math.isfinite(rt.pose.last_valid_capture_s) else None,
    )
    twin = rt.backend.twin
    truth = None
    if twin is not None:
        tp, tn = twin.true_tip_pose_w()
        ta, tb = angles_from_n(tn, cfg.world_from_holder.rotation)
        ph = twin.physio_now
        truth = TruthTelemetry(tuple(tp.tolist()), tuple(tn.tolist()), ta * _DEG, tb * _DEG,
                               None if ph is None else ph.cardiac_phase,
                               None if ph is None else 60.0 / ph.heart_rate_bpm,
                               None if ph is None else ph.respiratory_phase)
    driven = res is not None and out is not None
    tau = ct.tau_body_nm.tolist()
    info = {} if out is None else {k: _info_value(v) for k, v in out.info.items()}
    trial = rt.trial
    return {
        "seq": lp.seq,
        "t_s": t,
        "state": sf.state,
        "mode": ctl.mode,
        "owner": rt.owner,
        "faults": _faults(rt),
        "hold_reason": sup.hold_reason if sf.state == "hold" else "",
        "tip": tip,
        "ref": ReferenceTelemetry(lp.alpha_ref_rad * _DEG, lp.beta_ref_rad * _DEG),
        "currents": CurrentsTelemetry(tuple(i_cmd.tolist()), tuple(rd.coil.measured_a.tolist()),
                                      tuple(i_pinv.tolist()), limit),
        "field": FieldTelemetry(b_w, g5, angle_deg(b_w, n_w) if have else 0.0),
        "torque": TorqueTelemetry((tau[0], tau[1]), float(residual), clip_res, ratio),
        "allocation": AllocationTelemetry(res.method if res is not None else rt.allocation_method if have else "none",
                                          bool(res.active_constraint) if driven else False,
                                          bool(res.pinv_violation) if driven else False,
                                          float(res.solve_us) if res is not None else 0.0),
        "advancer": AdvancerTelemetry(float(rd.advancer.speed_mm_s), float(rd.advancer.insertion_mm),
                                      float(wr.advancer_mm_s)),
        "thermal": ThermalTelemetry(tuple(sup.theta.tolist())),
        "operator": OperatorTelemetry(op.seq, op.enable, (t - op.t_received_s) * 1e3
                                      if math.isfinite(op.t_received_s) else None),
        "controller": ControllerTelemetry(ctl.repetitive_enabled, ctl.field_alignment.field_t * 1e3,
                                          ctl.attitude.kp_nm_per_rad, info, *ctl.disturbance_status()),
        "trial": trial.status() if trial is not None else None,
        "truth": truth,
        "events": _events(rt),
        "headroom": _headroom(rt, t, es, al, i_cmd, limit),
    }
