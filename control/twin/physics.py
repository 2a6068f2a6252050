"""The twin's integrators (pure functions, plain floats inside the loops for speed).

- ``amplifier_chunk``: n substeps of the per-coil current loops (control.twin.amplifier) for a
  zero-order-held setpoint, with the bus-voltage rate limit, the output current limit, the
  watchdog ramp, a faulted coil (output decays with the coil's L/R) and a stuck coil (frozen).
  A closed-form fast path covers the common case (constant setpoint, no limit active).
- ``tip_chunk``: n substeps of the tip's rotation on S² about the pivot (docs/architecture.md §3):
  ``J ω̇ = Π_n(τ_c + τ_el) − c ω``, ``ṅ = ω × n``, ω ⟂ n, with the magnetic effective torque
  ``τ_c = m × b + ℓ n × f``, ``f = (∇b) m`` (gradient symmetric), ``m = |m| n``, i.e.
  ``τ_c = |m| n × b + ℓ |m| n × (∇b) n``, and the elastic restoring torque
  ``τ_el = k θ û`` towards the rest direction r (θ = ∠(n, r), û = n × r / |n × r|; small-angle
  ``k n × r``).  Symplectic Euler with implicit damping; n is advanced by the exact rotation
  about ω_new.  For a small-angle torque input the scheme leads the exact ZOH response by half a
  substep (accounted for in the delay budget, control.twin.system.delay_budget).

  Contact mechanics the controller does not model (both off unless the preset sets them):
  a wall: when ψ = ∠(n, t) from the local centreline tangent t exceeds ψ_w (the magnet touches
  the vessel wall, ψ_w = asin((r_vessel − r_magnet)/ℓ)), a stiff restoring torque
  ``k_w (ψ − ψ_w) n × t / |n × t|``; Coulomb friction with stick-slip: a sliding tip feels
  ``τ_f = ν (τ_0 + μ |τ_el + τ_wall|)`` against its angular velocity (μ: the friction
  coefficient on the restoring torque, i.e. on the wall's normal load), a stuck tip stays put
  while the rest of the torque ⟂ n stays within ``s τ_f`` (s: stiction ratio).  ν is a slowly
  varying level (drawn by the system per chunk), so the stick band moves from cycle to cycle:
  an error repetitive control cannot learn.  Implicit (velocity-level) friction step: the
  trial velocity after all other torques either falls inside the friction impulse (stick,
  ω = 0) or is reduced by it along its own direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AmpParams:
    phi: tuple[float, float, float, float]      # Φ row-major
    gamma: tuple[float, float]                  # Γ
    inductance_h: float
    resistance_ohm: float
    bus_voltage_v: float
    limit_a: float
    ramp_a_per_step: float
    fault_decay: float                          # exp(−R dt / L)
    dt_s: float
    # Closed form for k = 1..K steps: x_k = P_k x_0 + Q_k u.
    p_pow: np.ndarray                           # (K, 2, 2)
    q_sum: np.ndarray                           # (K, 2)


def make_amp_params(
    phi: np.ndarray, gamma: np.ndarray, inductance_h: float, resistance_ohm: float, bus_voltage_v: float,
    limit_a: float, ramp_a_per_s: float, dt_s: float, max_chunk: int,
) -> AmpParams:
    p = np.empty((max_chunk, 2, 2))
    q = np.empty((max_chunk, 2))
    pk, qk = np.eye(2), np.zeros(2)
    for k in range(max_chunk):
        pk, qk = phi @ pk, phi @ qk + gamma
        p[k], q[k] = pk, qk
    return AmpParams(
        tuple(float(x) for x in phi.ravel()), (float(gamma[0]), float(gamma[1])), inductance_h, resistance_ohm,
        bus_voltage_v, limit_a, ramp_a_per_s * dt_s, math.exp(-resistance_ohm * dt_s / inductance_h), dt_s, p, q,
    )


def amplifier_chunk(
    prm: AmpParams, i_a: list[float], w_a_s: list[float], u_a: list[float], n: int,
    ramp: bool, fault_coil: int | None, stuck_coil: int | None,
    switch: tuple[int, list[float]] | None = None,
) -> np.ndarray:
    """Advance the loops ``n`` substeps in place (i, w, u lists per coil); returns the currents
    after each substep (n, C).  ``ramp``: the watchdog ramps the setpoints towards 0 (until a
    switch); ``switch = (j, u_new)``: a new setpoint acts from substep j (1 ≤ j < n) on."""
    nc = len(i_a)
    if not ramp and fault_coil is None and stuck_coil is None and n <= prm.q_sum.shape[0]:
        x0 = np.array([i_a, w_a_s])                                  # (2, C)
        if switch is None:
            xs = prm.p_pow[:n] @ x0 + prm.q_sum[:n, :, None] * np.asarray(u_a)[None, None, :]   # (n, 2, C)
        else:
            j, u2 = switch
            x1 = prm.p_pow[:j] @ x0 + prm.q_sum[:j, :, None] * np.asarray(u_a)[None, None, :]
            x2 = prm.p_pow[: n - j] @ x1[-1] + prm.q_sum[: n - j, :, None] * np.asarray(u2)[None, None, :]
            xs = np.concatenate([x1, x2])
        cur, rate = xs[:, 0], xs[:, 1]
        if (
            float(np.abs(prm.inductance_h * rate + prm.resistance_ohm * cur).max()) <= prm.bus_voltage_v
            and float(np.abs(cur).max()) <= prm.limit_a
        ):
            i_a[:] = cur[-1].tolist()
            w_a_s[:] = rate[-1].tolist()
            if switch is not None:
                u_a[:] = switch[1]
            return cur
    p00, p01, p10, p11 = prm.phi
    g0, g1 = prm.gamma
    L, R, V, lim, dt = prm.inductance_h, prm.resistance_ohm, prm.bus_voltage_v, prm.limit_a, prm.dt_s
    step = prm.ramp_a_per_step
    out = np.empty((n, nc))
    for k in range(n):
        if switch is not None and k == switch[0]:
            u_a[:] = switch[1]
            ramp = False
        for c in range(nc):
            if ramp:
                uc = u_a[c]
                u_a[c] = uc - step if uc > step else (uc + step if uc < -step else 0.0)
            if c == stuck_coil:
                continue
            ic, wc = i_a[c], w_a_s[c]
            if c == fault_coil:
                i2, w2 = ic * prm.fault_decay, 0.0
            else:
                uc = u_a[c]
                i2 = p00 * ic + p01 * wc + g0 * uc
                w2 = p10 * ic + p11 * wc + g1 * uc
                wmax = (V - R * ic) / L
                wmin = (-V - R * ic) / L
                if w2 > wmax or w2 < wmin:
                    w2 = wmax if w2 > wmax else wmin
                    i2 = ic + 0.5 * dt * (wc + w2)
                if i2 > lim:
                    i2, w2 = lim, min(w2, 0.0)
                elif i2 < -lim:
                    i2, w2 = -lim, max(w2, 0.0)
            i_a[c], w_a_s[c] = i2, w2
        out[k] = i_a
    return out


@dataclass(frozen=True)
class TipParams:
    m_abs_am2: float
    lever_m: float
    stiffness_nm_per_rad: float
    inertia_kg_m2: float
    damping_nms_per_rad: float
    dt_s: float
    friction_coefficient: float = 0.0           # μ on the restoring torque
    friction_torque_nm: float = 0.0             # τ_0
    stiction_ratio: float = 1.0                 # s ≥ 1
    wall_stiffness_nm_per_rad: float = 0.0      # k_w (0: no wall)

    @property
    def has_friction(self) -> bool:
        return self.friction_coefficient > 0.0 or self.friction_torque_nm > 0.0


@dataclass
class ContactState:
    """Mutable contact state of the tip: stuck flag, friction level ν, wall angle ψ_w (rad) and
    the local centreline tangent t (H)."""

    stuck: bool = False
    level: float = 1.0
    wall_angle_rad: float = math.pi
    tangent_h: tuple[float, float, float] = (0.0, 0.0, 1.0)


def tip_chunk(
    prm: TipParams, n_h: list[float], w_h: list[float], rest_h: list[float],
    field_rows: list[list[float]], pivot_h_m: list[float], k0: int, contact: ContactState | None = None,
    tau_ext_h: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[list[tuple[float, ...]], tuple[float, float, float]]:
    """Advance the tip ``len(field_rows)`` substeps in place (n, ω lists, holder frame;
    ``contact`` updated in place when the preset has a wall or friction).

    ``field_rows[k]`` = (b_x, b_y, b_z, g_xx, g_xy, g_xz, g_yy, g_yz, g_zz): the true field (T)
    and gradient (T/m) at the magnet during substep k (holder frame).  Returns the history rows
    (step index, magnet centre (3) m, axis (3)) after each substep and the effective torque τ_c
    (N m, H) of the last substep.  ``tau_ext_h``: an external torque held over the chunk (N m,
    H; the physiological flow torque, control.twin.physiology)."""
    px, py, pz = pivot_h_m
    k = k0
    nx, ny, nz = n_h
    wx, wy, wz = w_h
    rx, ry, rz = rest_h
    ex, ey, ez = tau_ext_h
    m, lev, kel, dt = prm.m_abs_am2, prm.lever_m, prm.stiffness_nm_per_rad, prm.dt_s
    lm = lev * m
    hj = dt / prm.inertia_kg_m2
    inv = 1.0 / (1.0 + dt * prm.damping_nms_per_rad / prm.inertia_kg_m2)
    out: list[tuple[float, ...]] = []
    tcx = tcy = tcz = 0.0
    lev_n = prm.lever_m
    kw = prm.wall_stiffness_nm_per_rad if contact is not None else 0.0
    fric = contact is not None and prm.has_friction
    if contact is not None:
        qx, qy, qz = contact.tangent_h
        psi_w = contact.wall_angle_rad
        stuck = contact.stuck
        f_mu = prm.friction_coefficient * contact.level
        f_0 = prm.friction_torque_nm * contact.level
        f_s = prm.stiction_ratio
    for bx, by, bz, gxx, gxy, gxz, gyy, gyz, gzz in field_rows:
        # τ_c = m × b + ℓ n × f,  m = |m| n,  f = G m = |m| G n.
        fx = gxx * nx + gxy * ny + gxz * nz
        fy = gxy * nx + gyy * ny + gyz * nz
        fz = gxz * nx + gyz * ny + gzz * nz
        tcx = m * (ny * bz - nz * by) + lm * (ny * fz - nz * fy)
        tcy = m * (nz * bx - nx * bz) + lm * (nz * fx - nx * fz)
        tcz = m * (nx * by - ny * bx) + lm * (nx * fy - ny * fx)
        # Elastic restoring torque k θ û, û = n × r / |n × r|.
        cx = ny * rz - nz * ry
        cy = nz * rx - nx * rz
        cz = nx * ry - ny * rx
        s = math.sqrt(cx * cx + cy * cy + cz * cz)
        fac = kel * math.atan2(s, nx * rx + ny * ry + nz * rz) / s if s > 1e-12 else kel
        rx_ = fac * cx
        ry_ = fac * cy
        rz_ = fac * cz
        if kw > 0.0:
            # Wall: stiff restoring torque towards the tangent beyond ψ_w.
            dx = ny * qz - nz * qy
            dy = nz * qx - nx * qz
            dz = nx * qy - ny * qx
            sd = math.sqrt(dx * dx + dy * dy + dz * dz)
            psi = math.atan2(sd, nx * qx + ny * qy + nz * qz)
            if psi > psi_w and sd > 1e-12:
                fw = kw * (psi - psi_w) / sd
                rx_ += fw * dx
                ry_ += fw * dy
                rz_ += fw * dz
        tx = tcx + rx_ + ex
        ty = tcy + ry_ + ey
        tz = tcz + rz_ + ez
        tn = tx * nx + ty * ny + tz * nz
        wx = (wx + hj * (tx - tn * nx)) * inv
        wy = (wy + hj * (ty - tn * ny)) * inv
        wz = (wz + hj * (tz - tn * nz)) * inv
        wn = math.sqrt(wx * wx + wy * wy + wz * wz)
        if fric:
            # Coulomb friction, implicit: stick if the trial velocity is within the impulse.
            tf = f_0 + f_mu * math.sqrt(rx_ * rx_ + ry_ * ry_ + rz_ * rz_)
            imp = hj * tf * inv
            if wn <= (f_s * imp if stuck else imp):
                wx = wy = wz = wn = 0.0
                stuck = True
            else:
                sc = 1.0 - imp / wn
                wx, wy, wz, wn = wx * sc, wy * sc, wz * sc, wn - imp
                stuck = False
        if wn > 1e-15:
            ph = wn * dt
            cp, sp = math.cos(ph), math.sin(ph) / wn
            # n' = n cos φ + (ω̂ × n) sin φ  (ω ⟂ n)
            ax = wy * nz - wz * ny
            ay = wz * nx - wx * nz
            az = wx * ny - wy * nx
            nx, ny, nz = nx * cp + ax * sp, ny * cp + ay * sp, nz * cp + az * sp
            nn = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
            nx, ny, nz = nx * nn, ny * nn, nz * nn
            wd = wx * nx + wy * ny + wz * nz
            wx, wy, wz = wx - wd * nx, wy - wd * ny, wz - wd * nz
        k += 1
        out.append((k, px + lev_n * nx, py + lev_n * ny, pz + lev_n * nz, nx, ny, nz))
    n_h[:] = (nx, ny, nz)
    w_h[:] = (wx, wy, wz)
    if fric:
        contact.stuck = stuck
    return out, (tcx, tcy, tcz)


def truth_rows_h(truth, world_from_holder, mpem_to_world, p_h: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The true field model's per-ampere rows at ``p_h`` in the holder frame H, for the tip chunks:
    ``f`` (C, 9) ``[b (T/A), g_xx, g_xy, g_xz, g_yy, g_yz, g_zz (T/(m A))]``, the offset's ``f0`` (9,),
    and their first-order change with position ``df`` (C, 9, 3), ``df0`` (9, 3) (b moves with the
    gradient; the gradient rows are held).  ``truth`` is an ``MpemModel`` in its own frame M."""
    r_hm = world_from_holder.rotation.T @ mpem_to_world.rotation
    p_m = mpem_to_world.inverse().apply(world_from_holder.apply(p_h))
    b_m, g_m = truth.field_gradient_per_amp(p_m)
    b0_m, g0_m = truth.offset_field(p_m)
    g_h = np.einsum("ij,cjk,lk->cil", r_hm, g_m, r_hm)            # (C, 3, 3)
    g0_h = r_hm @ g0_m @ r_hm.T
    rows, cols = [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]
    f = np.concatenate([b_m @ r_hm.T, g_h[:, rows, cols]], axis=1)
    f0 = np.concatenate([r_hm @ b0_m, g0_h[rows, cols]])
    df = np.concatenate([g_h, np.zeros((g_h.shape[0], 6, 3))], axis=1)
    df0 = np.concatenate([g0_h, np.zeros((6, 3))], axis=0)
    return f, f0, df, df0


def truth_field_w(truth, mpem_to_world, p_w: np.ndarray, currents_a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The true field b (3,) T and gradient 5-vector g (5,) T/m at ``p_w`` (m, W) for effective
    currents (A): the truth model ``truth`` in its frame M, rotated into W."""
    b_m, g_m = truth.field(mpem_to_world.inverse().apply(p_w), currents_a)
    r = mpem_to_world.rotation
    g_w = r @ g_m @ r.T
    return r @ b_m, np.array([g_w[0, 0], g_w[0, 1], g_w[0, 2], g_w[1, 1], g_w[1, 2]])


def ramped_travel(v0_m_s: float, v_target_m_s: float, a_max_m_s2: float, h_s: float) -> tuple[float, float]:
    """Distance (m) and final speed (m/s) over ``h_s`` of a drive that ramps from ``v0`` towards
    ``v_target`` at ``a_max`` and then holds it (trapezoidal speed profile)."""
    dv = v_target_m_s - v0_m_s
    if abs(dv) <= a_max_m_s2 * h_s:
        t1 = abs(dv) / a_max_m_s2 if a_max_m_s2 > 0 else 0.0
        ds = v0_m_s * t1 + 0.5 * math.copysign(a_max_m_s2, dv) * t1 * t1 + v_target_m_s * (h_s - t1)
        return ds, v_target_m_s
    return v0_m_s * h_s + 0.5 * math.copysign(a_max_m_s2, dv) * h_s * h_s, v0_m_s + math.copysign(a_max_m_s2 * h_s, dv)


def ou_step(x: float, h_s: float, tau_s: float, sigma: float, z: float) -> float:
    """One exact step of an Ornstein–Uhlenbeck process of correlation time ``tau_s`` and stationary
    standard deviation ``sigma`` over ``h_s``, driven by the standard normal draw ``z``."""
    a = math.exp(-h_s / tau_s)
    return a * x + sigma * math.sqrt(1.0 - a * a) * z
