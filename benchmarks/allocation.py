"""Allocation benchmark: pinv, constrained (the active-set solver, warm-started; OSQP with the
KKT acceptance test; the face enumeration alone), Λ per pose, and the loop's ``allocate``
section (Λ from the MPEM model at the pose and the allocation) inside a batch run: the α trial
at 437 mm, and an operator steering in manual torque mode (the current limit active in most
periods), split by active constraint (``emns bench --only server`` measures the same in the
live loop process).

Targets on one core: constrained p99 ≤ 150 µs; field + Λ evaluation ≤ 50 µs per pose.
The trajectory cases follow the paper's Fig. allocation_limit: the tip 437 mm from the
cover, α swinging ±5°, a body torque rotating in the torque plane with a magnitude between
the largest pinv realises within 45 A and the largest any allocation realises (so only the
nullspace realises it, as in the paper) — successive problems are similar, as in the loop.
The random cases (any pose and direction, torques 1.05–3× beyond pinv's reach) are the
harder, cold-started mix.
"""

from __future__ import annotations

import itertools

import numpy as np

from benchmarks.timing import summary_us, time_calls
from control.allocation import QpAllocator, allocate, allocate_field, allocation_matrix, solve_box_qp_exact
from control.config import CONFIG_DIR, load_config
from control.frames import body_rotation
from control.headroom import headroom_at_pose
from control.magnetics import load_mpem
from control.workspace import exact_max_torque_along_nm, pinv_max_torque_along_nm


def _trajectory_cases(cfg, model, n_cases: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(Λ, τ) in the MPEM frame along a 100 Hz saturating trajectory at 437 mm."""
    w2m = cfg.mpem_to_world.inverse()
    r_wh = cfg.world_from_holder.rotation
    i_max = cfg.coils.current_limit_a
    p_m = w2m.apply(np.array([0.0, 0.0, 0.437]))
    out = []
    for k in range(n_cases):
        t_s = 0.01 * k
        r_wb = body_rotation(np.radians(5.0 * np.sin(2 * np.pi * 0.75 * t_s)), 0.0, r_wh)
        n_m = w2m.apply_vector(r_wb[:, 2])
        lam = allocation_matrix(n_m, p_m, model, cfg.tip.m_abs_am2, cfg.tip.lever_m)
        phi = 2 * np.pi * 0.3 * t_s
        dir_m = w2m.apply_vector(r_wb @ np.array([np.cos(phi), np.sin(phi), 0.0]))
        s_pinv = pinv_max_torque_along_nm(lam, dir_m, i_max)
        s_exact = exact_max_torque_along_nm(lam, n_m, dir_m, i_max)
        frac = 0.6 + 0.35 * np.sin(2 * np.pi * 0.5 * t_s)
        out.append((lam, dir_m * (s_pinv + frac * (s_exact - s_pinv))))
    return out


def _random_cases(cfg, model, rng: np.random.Generator, n_cases: int, saturating: bool):
    """(Λ, τ) at random poses in the workspace (W: |x|, |y| ≤ 0.1 m, z ∈ [0.25, 0.55] m)."""
    w2m = cfg.mpem_to_world.inverse()
    i_max = cfg.coils.current_limit_a
    out = []
    for _ in range(n_cases):
        p_w = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.25, 0.55)])
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        lam = allocation_matrix(n, w2m.apply(p_w), model, cfg.tip.m_abs_am2, cfg.tip.lever_m)
        u = np.cross(n, rng.normal(size=3))
        u /= np.abs(np.linalg.pinv(lam) @ u).max() / i_max
        out.append((lam, u * (rng.uniform(1.05, 3.0) if saturating else rng.uniform(0.1, 0.95))))
    return out


def _cycling(cases, fn):
    it = itertools.cycle(cases)

    def call() -> object:
        lam, tau = next(it)
        return fn(lam, tau)

    return call


def _in_loop(config_overlays: list | None, backend: str, duration_s: float) -> dict:
    """The ``allocate`` section (µs) of every period of the α trial at 437 mm (config/trials/
    alpha_437mm.yaml, constrained allocation beyond pinv's reach in part of each cycle) on the
    batch twin with ``pose_source: twin_pose``, with the given QP backend."""
    from control.config import config_from_dict
    from control.runners import BatchRunner
    from control.runtime import build_runtime
    from control.trials import TrialDriver, load_spec, spec_config

    spec = load_spec(CONFIG_DIR / "trials" / "alpha_437mm.yaml").model_copy(update={"duration_s": duration_s})
    data = spec_config(spec, config_overlays).model_dump(mode="json")
    data["loop"]["pose_source"] = "twin_pose"
    cfg = config_from_dict(data)
    rt = build_runtime(cfg, seed=spec.seed, realtime=False, preset=spec.environment)
    rt.qp = QpAllocator(cfg.coils.n_coils, backend=backend)
    rt.backend.twin.place_tip(spec.tip_position_w())
    sections, active, methods = [], [], {}

    def on_frame(frame) -> None:
        al = frame.allocation
        if frame.state == "running" and al.method != "none":
            sections.append(frame.timing.sections_us["allocate"])
            active.append(al.active_constraint)
            methods[al.method] = methods.get(al.method, 0) + 1

    try:
        rt.start_trial(TrialDriver(spec))
        BatchRunner(rt).run(round(duration_s / rt.period_s) + 2, on_frame=on_frame)
    finally:
        rt.close()
    sec, act = np.asarray(sections), np.asarray(active, dtype=bool)
    out = summary_us(sec)
    # the constrained periods alone (where the nullspace redistribution runs): the budget's figure
    out["constrained_periods"] = summary_us(sec[act], target_p99_us=150.0) if act.any() else None
    out.update(active_fraction=round(float(act.mean()), 3), methods=methods)
    return out


def _steering(config_overlays: list | None, periods: int, steer_norm: float = 0.5) -> dict:
    """The ``allocate`` section (µs) of the default runtime (``twin_pose``, batch clock) steered in
    manual torque mode as the server benchmark's steering phase does (``benchmarks.live_clients``:
    ``steer_norm`` of the manual limit turning at STEER_HZ, at 437 mm), split by whether the
    current limit was active; the slack-time work of the real-time runner between periods (the
    actuation cache's refresh, the headroom), the garbage collector kept out of the periods.
    Scheduled ``SCHED_FIFO`` like the loop process where permitted (else the figures include
    preemption by the machine's other processes), with a 2 ms pause after each period."""
    import gc
    import math
    import os
    import time

    from benchmarks.live_clients import STEER_HZ
    from control.config import config_from_dict, deep_merge, load_config_dict
    from control.runtime import build_runtime

    cfg = config_from_dict(deep_merge(load_config_dict(config_overlays), {"loop": {"pose_source": "twin_pose"}}))
    rt = build_runtime(cfg, seed=0, realtime=False, preset=cfg.twin.guidewire.preset)
    rt.submit({"type": "claim", "owner": "operator"}, source="server")
    sections, active, evaluations = [], [], 0
    policy = os.sched_getscheduler(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        scheduling = "SCHED_FIFO 10"
    except (OSError, AttributeError):
        scheduling = "normal"
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        for k in range(periods + 50):
            if k == 2:
                rt.submit({"type": "mode", "mode": "manual"})
            if k >= 3:
                phi = 2.0 * math.pi * STEER_HZ * k * rt.period_s
                rt.submit({"type": "command", "seq": k, "enable": True,
                           "torque_norm": [steer_norm * math.cos(phi), steer_norm * math.sin(phi)]})
            rt.clock.sleep_until(rt.clock.now() + rt.period_s)
            ev = rt.actuation.evaluations
            frame = rt.step()
            if k >= 50 and frame.state == "running" and frame.allocation.solve_us > 0.0:
                sections.append(frame.timing.sections_us["allocate"])
                active.append(frame.allocation.active_constraint)
                evaluations += rt.actuation.evaluations != ev
            rt.slack_work(refresh_model=True)
            gc.collect(0)
            time.sleep(0.002)
    finally:
        gc.enable()
        gc.unfreeze()
        if scheduling != "normal":
            os.sched_setscheduler(0, policy, os.sched_param(0))
        rt.close()
    sec, act = np.asarray(sections), np.asarray(active, dtype=bool)
    return {"constrained": summary_us(sec[act], target_p99_us=150.0) if act.any() else None,
            "unconstrained": summary_us(sec[~act]) if (~act).any() else None,
            "active_fraction": round(float(act.mean()), 3) if act.size else 0.0,
            "periods_evaluating_the_model": evaluations, "scheduling": scheduling}


def run(quick: bool = False, config_overlays: list | None = None) -> dict:
    cfg = load_config(config_overlays)
    model = load_mpem(cfg.resolve(cfg.magnetics.model_file))
    i_max = cfg.coils.current_limit_a
    eps = cfg.allocation.epsilon
    reps = 1000 if quick else 6000
    rng = np.random.default_rng(0)
    traj = _trajectory_cases(cfg, model, reps)
    rand_sat = _random_cases(cfg, model, rng, 500 if quick else 2000, saturating=True)
    rand_ok = _random_cases(cfg, model, rng, 200, saturating=False)
    lam_cols = traj[0][0].shape[1]
    out: dict = {}

    for backend in QpAllocator.BACKENDS:
        solver = QpAllocator(lam_cols, backend=backend)
        results = [allocate(lam, tau, i_max, eps=eps, solver=solver) for lam, tau in traj]
        solver = QpAllocator(lam_cols, backend=backend)
        t_traj = time_calls(_cycling(traj, lambda lam, tau, q=solver: allocate(lam, tau, i_max, eps=eps, solver=q)),
                            reps)
        solver = QpAllocator(lam_cols, backend=backend)
        rand_results = [allocate(lam, tau, i_max, eps=eps, solver=solver) for lam, tau in rand_sat]
        t_rand = time_calls(_cycling(rand_sat, lambda lam, tau, q=solver: allocate(lam, tau, i_max, eps=eps,
                                                                                   solver=q)), reps)
        out[f"constrained_trajectory_437mm_warm_{backend}"] = summary_us(t_traj, target_p99_us=150.0)
        out[f"constrained_random_saturating_{backend}"] = summary_us(t_rand, target_p99_us=150.0)
        out[f"trajectory_status_{backend}"] = _count(r.qp_status for r in results)
        out[f"random_status_{backend}"] = _count(r.qp_status for r in rand_results)
        if backend == "active_set":
            active = np.array([r.active_constraint for r in results])
            residual = np.array([r.residual_rel for r in results])

    clip_res = np.array([allocate(lam, tau, i_max, method="clip").residual_rel for lam, tau in traj])

    def exact_only(lam: np.ndarray, tau: np.ndarray) -> object:
        s0 = np.linalg.norm(lam, 2)
        return solve_box_qp_exact(lam / s0, tau / (s0 * i_max), eps)

    t_exact = time_calls(_cycling(rand_sat, exact_only), reps)
    t_pinv = time_calls(_cycling(rand_ok, lambda lam, tau: allocate(lam, tau, i_max, method="pinv")), reps)

    w2m = cfg.mpem_to_world.inverse()
    p_m = w2m.apply(np.array([0.0, 0.0, 0.437]))
    n_m = w2m.apply_vector(cfg.world_from_holder.rotation[:, 2])
    t_lambda = time_calls(lambda: allocation_matrix(n_m, p_m, model, cfg.tip.m_abs_am2, cfg.tip.lever_m), reps)
    a_b = model.actuation_matrix(p_m)[:3]
    b_sp = np.array([0.0, 0.003, 0.0])
    t_field = time_calls(lambda: allocate_field(a_b, b_sp, i_max), reps)
    solver = QpAllocator(lam_cols)

    def full(lam_tau: tuple) -> object:
        lam = allocation_matrix(n_m, p_m, model, cfg.tip.m_abs_am2, cfg.tip.lever_m)
        return allocate(lam, lam_tau[1], i_max, eps=eps, solver=solver)

    t_full = time_calls(_cycling(traj, lambda lam, tau: full((lam, tau))), reps)
    lam0 = allocation_matrix(n_m, p_m, model, cfg.tip.m_abs_am2, cfg.tip.lever_m)
    r_wb = cfg.world_from_holder.rotation  # the body frame at α = β = 0
    r_wm = cfg.mpem_to_world.rotation
    t_headroom = time_calls(lambda: headroom_at_pose(lam0, r_wb, r_wm, i_max, np.zeros(lam_cols)), reps // 5)
    out.update({
        "headroom_at_pose_36_directions": summary_us(t_headroom),
        "pinv_feasible": summary_us(t_pinv),
        "exact_enumeration_only": summary_us(t_exact),
        "lambda_per_pose": summary_us(t_lambda, target_p99_us=50.0),
        "field_alignment_allocation": summary_us(t_field),
        "lambda_plus_constrained_per_period": summary_us(t_full),
        "trajectory_active_fraction": round(float(active.mean()), 3),
        "trajectory_residual_rel_median_active": float(np.median(residual[active])),
        "trajectory_residual_rel_max_active": float(residual[active].max()),
        "trajectory_clip_residual_rel_median_active": float(np.median(clip_res[active])),
    })
    for backend in QpAllocator.BACKENDS:
        out[f"loop_allocate_section_alpha_437mm_{backend}"] = _in_loop(config_overlays, backend,
                                                                       4.0 if quick else 20.0)
    out["loop_allocate_section_steering_437mm"] = st = _steering(config_overlays, 500 if quick else 3000)
    c, u = st["constrained"] or {}, st["unconstrained"] or {}
    print(f"[allocation] steering in the loop ({st['scheduling']}; manual torque at 437 mm,"
          f" {st['active_fraction'] * 100:.0f} % of the periods constrained): allocate section p50/p99 constrained"
          f" {c.get('median_us', float('nan')):.0f}/{c.get('p99_us', float('nan')):.0f} µs (target p99 ≤ 150 µs),"
          " unconstrained"
          f" {u.get('median_us', float('nan')):.0f}/{u.get('p99_us', float('nan')):.0f} µs;"
          f" {st['periods_evaluating_the_model']} periods evaluated the field model", flush=True)
    return out


def _count(items) -> dict[str, int]:
    out: dict[str, int] = {}
    for k in items:
        out[k] = out.get(k, 0) + 1
    return out
