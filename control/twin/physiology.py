"""Physiological disturbances of the twin (docs/architecture.md §3, "Physiological motion"):
cardiac and respiratory motion of the vessel and the holder, a pulsatile flow torque on the
tip, and a heart rate that drifts so the disturbance is not exactly periodic.

Model (all pure functions of the two rhythm phases, in cycles):

- heart rate ``f_c(t) = (HR_0 + r t + A_hrv sin(2π t / T_hrv) + w(t)) / 60`` Hz, with ``r`` a
  ramp (bpm/min), a sinusoidal heart-rate variability and ``w`` an Ornstein–Uhlenbeck random
  walk (stationary σ ``hr_walk_bpm``, correlation time ``hr_walk_correlation_s``); the cardiac
  phase ``φ_c = ∫ f_c dt`` advances on a fixed 1 ms grid (midpoint rule), so the realisation
  depends on the seed and time only, never on how the twin chunks its substeps;
- respiration at ``f_r = (RR + A_rrv sin(2π t / T_rrv)) / 60`` Hz (constant unless the
  respiratory-rate variability ``rrv_amplitude_per_min`` is set), its phase in closed form;
- a rhythm's waveform ``s(φ) = Σ_k a_k sin(2π k φ + θ_k)`` (``a_1 = 1``: the configured
  amplitude is that of the fundamental, harmonic k has ``a_k`` times it);
- vessel motion relative to the holder (frame H): the pivot translates by
  ``d_v = Σ_rhythms A_t s(φ) u_t`` and the vessel's rest direction (and the wall's tangent)
  rotates by ``θ_v = Σ A_r s(φ) u_r`` (rotation vector, rad) about the pivot;
- holder motion in W: a translation ``d_h = Σ A_h s(φ) u_h`` (what motion capture sees);
- pulsatile flow along the vessel tangent t, ``v(t) = v̄ (1 + PI · s_c(φ_c) / (max s_c − min s_c))``
  (PI: Gosling's pulsatility index (v_max − v_min)/v̄; s_c has zero mean), and its cross-flow drag on the magnet
  ``F = ½ ρ C_d d L |v_⊥| v_⊥``, ``v_⊥ = v t − (v t · n) n``, acting at the magnet centre:
  ``τ_flow = ℓ n × F`` (N m, H).

Default figures (cerebral vessels; the paper's anatomy is a cerebral model):
heart rate 72 bpm in the adult resting range 60–90 bpm; respiration 15 /min in 12–18 /min;
brain-parenchyma excursion over a cardiac cycle at most 0.5 mm (Poncelet et al., Radiology
185:645, 1992): fundamental 0.2 mm, with the default harmonics 0.53 mm peak to peak; the
vessel's rotation that excursion makes over the ≈ 50 mm of free wire behind the tip,
0.5 mm / 50 mm ≈ 0.6° peak to peak (fundamental 0.25°, 0.67° peak to peak); respiratory motion of the heart
4.9 mm and 1.5° (Shechter et al., IEEE TMI 23:1046, 2004), of which the head on a table
keeps far less: a fifth (1.0 mm, 0.3°; an assumption, no cited figure for the head);
flow: MCA mean velocity 0.62 m/s (Aaslid et al., J Neurosurg 57:769, 1982), intracranial
pulsatility index 0.79 (healthy young adults, Fluids Barriers CNS 20:65, 2023), blood density
1060 kg/m³, cylinder cross-flow drag coefficient 1.2 (Re ≈ 100 for a 0.6 mm magnet);
heart-rate walk σ 3 bpm over 30 s (short-term HRV of a few bpm, Task Force of the ESC/NASPE,
Circulation 93:1043, 1996).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from pydantic import Field, field_validator, model_validator

from control.schema import StrictModel

GRID_S = 1e-3          # the phase integrator's fixed step (s)

Vec3 = tuple[float, float, float]


def _unit(v: Vec3) -> Vec3:
    a = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(a))
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"an axis must be a non-zero finite vector, got {v}")
    return tuple(float(x) for x in a / n)  # type: ignore[return-value]


class RhythmMotion(StrictModel):
    """One rhythm's rigid motion: amplitudes of the fundamental, axes (normalised on load)."""

    vessel_translation_mm: float = Field(0.0, ge=0.0, le=20.0)
    vessel_translation_axis_h: Vec3 = Field((0.0, 0.0, 1.0), validate_default=True)
    vessel_rotation_deg: float = Field(0.0, ge=0.0, le=20.0)
    vessel_rotation_axis_h: Vec3 = Field((1.0, 1.0, 0.0), validate_default=True)
    holder_translation_mm: float = Field(0.0, ge=0.0, le=20.0)
    holder_translation_axis_w: Vec3 = Field((0.0, 0.0, 1.0), validate_default=True)
    harmonics: list[float] = Field(default_factory=lambda: [1.0], min_length=1, max_length=8)
    phases_deg: list[float] = Field(default_factory=list, max_length=8)

    @field_validator("vessel_translation_axis_h", "vessel_rotation_axis_h", "holder_translation_axis_w")
    @classmethod
    def _axis(cls, v: Vec3) -> Vec3:
        return _unit(v)

    @field_validator("harmonics")
    @classmethod
    def _harmonics(cls, v: list[float]) -> list[float]:
        if abs(v[0] - 1.0) > 1e-12 or any(not (0.0 <= a <= 2.0) for a in v):
            raise ValueError("harmonics: relative amplitudes in [0, 2], the fundamental's (first) is 1")
        return v


def _cardiac_default() -> RhythmMotion:
    return RhythmMotion(vessel_translation_mm=0.2, vessel_rotation_deg=0.25, holder_translation_mm=0.0,
                        harmonics=[1.0, 0.5, 0.25], phases_deg=[0.0, -40.0, -80.0])


def _respiratory_default() -> RhythmMotion:
    return RhythmMotion(vessel_translation_mm=1.0, vessel_rotation_deg=0.3, holder_translation_mm=1.0,
                        harmonics=[1.0, 0.2], phases_deg=[0.0, 90.0])


class PhysiologyConfig(StrictModel):
    """``twin.physiology``: physiological disturbances (module docstring; default off: the
    paper's trials were in a static phantom)."""

    enabled: bool = False
    heart_rate_bpm: float = Field(72.0, ge=30.0, le=200.0)
    hr_ramp_bpm_per_min: float = Field(0.0, ge=-60.0, le=60.0)
    hrv_amplitude_bpm: float = Field(0.0, ge=0.0, le=30.0)
    hrv_period_s: float = Field(10.0, gt=1.0, le=600.0)
    hr_walk_bpm: float = Field(3.0, ge=0.0, le=30.0)
    hr_walk_correlation_s: float = Field(30.0, gt=0.1, le=3600.0)
    hr_min_bpm: float = Field(40.0, ge=20.0, le=200.0)
    hr_max_bpm: float = Field(150.0, ge=30.0, le=250.0)
    respiration_per_min: float = Field(15.0, ge=4.0, le=40.0)
    rrv_amplitude_per_min: float = Field(0.0, ge=0.0, le=10.0)
    rrv_period_s: float = Field(30.0, gt=1.0, le=600.0)
    cardiac: RhythmMotion = Field(default_factory=_cardiac_default)
    respiratory: RhythmMotion = Field(default_factory=_respiratory_default)
    flow_mean_m_s: float = Field(0.62, ge=0.0, le=3.0)
    flow_pulsatility_index: float = Field(0.79, ge=0.0, le=2.0)
    blood_density_kg_m3: float = Field(1060.0, gt=0.0, le=3000.0)
    drag_coefficient: float = Field(1.2, ge=0.0, le=5.0)

    @model_validator(mode="after")
    def _breathing(self) -> PhysiologyConfig:
        if self.rrv_amplitude_per_min >= self.respiration_per_min:
            raise ValueError("rrv_amplitude_per_min must be below respiration_per_min (the rate stays positive)")
        return self


# --- pure functions -------------------------------------------------------------------------------


def waveform(phase_cycles: float | np.ndarray, harmonics: list[float], phases_deg: list[float]
             ) -> float | np.ndarray:
    """``s(φ) = Σ_k a_k sin(2π k φ + θ_k)`` (dimensionless; θ_k = 0 where not given)."""
    out = 0.0 * np.asarray(phase_cycles, dtype=float)
    for k, a in enumerate(harmonics, start=1):
        th = math.radians(phases_deg[k - 1]) if k - 1 < len(phases_deg) else 0.0
        out = out + a * np.sin(2.0 * math.pi * k * np.asarray(phase_cycles, dtype=float) + th)
    return float(out) if np.ndim(out) == 0 else out


def waveform_range(harmonics: list[float], phases_deg: list[float]) -> float:
    """Peak-to-peak max s − min s over a cycle (sampled on 4096 points)."""
    return _range(tuple(harmonics), tuple(phases_deg))


@lru_cache(maxsize=64)
def _range(harmonics: tuple[float, ...], phases_deg: tuple[float, ...]) -> float:
    s = waveform(np.arange(4096) / 4096.0, list(harmonics), list(phases_deg))
    return float(np.max(s) - np.min(s))


def _waveform_scalar(phase: float, harmonics: list[float], phases_deg: list[float]) -> float:
    out = 0.0
    for k, a in enumerate(harmonics, start=1):
        th = math.radians(phases_deg[k - 1]) if k - 1 < len(phases_deg) else 0.0
        out += a * math.sin(2.0 * math.pi * k * phase + th)
    return out


def respiratory_phase(t_s: float, cfg: PhysiologyConfig) -> float:
    """``φ_r(t) = ∫ f_r dt`` (cycles) for ``f_r = (RR + A sin(2π t / P)) / 60``: closed form
    ``(RR t + A P (1 − cos(2π t / P)) / 2π) / 60``."""
    a, p = cfg.rrv_amplitude_per_min, cfg.rrv_period_s
    return (cfg.respiration_per_min * t_s + a * p * (1.0 - math.cos(2.0 * math.pi * t_s / p)) / (2.0 * math.pi)) / 60.0


def respiratory_period_s(t_s: float, cfg: PhysiologyConfig) -> float:
    """The instantaneous breathing period ``1 / f_r`` (s)."""
    rate = cfg.respiration_per_min + cfg.rrv_amplitude_per_min * math.sin(2.0 * math.pi * t_s / cfg.rrv_period_s)
    return 60.0 / rate


def heart_rate_bpm(t_s: float, cfg: PhysiologyConfig, walk_bpm: float = 0.0) -> float:
    """The instantaneous heart rate (bpm): base + ramp + sinusoidal HRV + walk, clipped to
    [hr_min_bpm, hr_max_bpm]."""
    hr = (cfg.heart_rate_bpm + cfg.hr_ramp_bpm_per_min * t_s / 60.0
          + cfg.hrv_amplitude_bpm * math.sin(2.0 * math.pi * t_s / cfg.hrv_period_s) + walk_bpm)
    return min(max(hr, cfg.hr_min_bpm), cfg.hr_max_bpm)


@dataclass(frozen=True)
class PhysioSample:
    """The disturbance at one time: rhythm phases (cycles), heart rate (bpm), vessel
    translation (m, H) and rotation vector (rad, H), holder translation (m, W), flow speed (m/s)."""

    t_s: float
    cardiac_phase: float
    respiratory_phase: float
    heart_rate_bpm: float
    vessel_translation_h_m: np.ndarray
    vessel_rotation_h_rad: np.ndarray
    holder_translation_w_m: np.ndarray
    flow_m_s: float


def motion_at(cfg: PhysiologyConfig, t_s: float, phase_c: float, phase_r: float, hr_bpm: float) -> PhysioSample:
    """The disturbance for given phases (module docstring)."""
    dv = np.zeros(3)
    rv = np.zeros(3)
    dh = np.zeros(3)
    for m, ph in ((cfg.cardiac, phase_c), (cfg.respiratory, phase_r)):
        s = _waveform_scalar(ph, m.harmonics, m.phases_deg)
        dv += 1e-3 * m.vessel_translation_mm * s * np.asarray(m.vessel_translation_axis_h)
        rv += math.radians(m.vessel_rotation_deg) * s * np.asarray(m.vessel_rotation_axis_h)
        dh += 1e-3 * m.holder_translation_mm * s * np.asarray(m.holder_translation_axis_w)
    c = cfg.cardiac
    sc = _waveform_scalar(phase_c, c.harmonics, c.phases_deg) / waveform_range(c.harmonics, c.phases_deg)
    v = cfg.flow_mean_m_s * (1.0 + cfg.flow_pulsatility_index * sc)
    return PhysioSample(t_s, phase_c, phase_r, hr_bpm, dv, rv, dh, max(v, 0.0))


def rotate(v: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """``v`` rotated by the rotation vector ``rotvec`` (rad), Rodrigues' formula."""
    th = float(np.linalg.norm(rotvec))
    if th < 1e-15:
        return np.asarray(v, dtype=float).copy()
    k = rotvec / th
    v = np.asarray(v, dtype=float)
    return v * math.cos(th) + np.cross(k, v) * math.sin(th) + k * float(k @ v) * (1.0 - math.cos(th))


def flow_torque_h(n_h: np.ndarray, tangent_h: np.ndarray, flow_m_s: float, lever_m: float, diameter_m: float,
                  length_m: float, density_kg_m3: float, drag_coefficient: float) -> np.ndarray:
    """Cross-flow drag torque about the pivot (N m, H): ``ℓ n × ½ ρ C_d d L |v_⊥| v_⊥``."""
    v = flow_m_s * np.asarray(tangent_h, dtype=float)
    n = np.asarray(n_h, dtype=float)
    v_perp = v - float(v @ n) * n
    f = 0.5 * density_kg_m3 * drag_coefficient * diameter_m * length_m * float(np.linalg.norm(v_perp)) * v_perp
    return lever_m * np.cross(n, f)


class PhysioClock:
    """The rhythms' phases and the heart-rate walk on the fixed ``GRID_S`` grid, generated in
    blocks of ``BLOCK`` grid steps (vectorised: the walk's AR(1) recursion in closed form, the
    phase a cumulative sum of the midpoint rates); ``sample(t)`` is the disturbance at the grid
    point at or before ``t``.  Times only move forward (older than the current block: error)."""

    BLOCK = 1000

    def __init__(self, cfg: PhysiologyConfig, seed: int = 0) -> None:
        if cfg.hr_min_bpm >= cfg.hr_max_bpm:
            raise ValueError("physiology: hr_min_bpm must be below hr_max_bpm")
        self.cfg = cfg
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 19]))
        self._a = math.exp(-GRID_S / cfg.hr_walk_correlation_s)
        self._sd = cfg.hr_walk_bpm * math.sqrt(1.0 - self._a * self._a)
        self._k0 = 0                         # grid index of the block's first entry
        self._phase = np.zeros(1)            # φ_c at grid points k0 .. k0 + len − 1
        self._walk = np.zeros(1)             # walk (bpm) at the same points

    def _next_block(self) -> None:
        n, cfg = self.BLOCK, self.cfg
        w0, p0 = float(self._walk[-1]), float(self._phase[-1])
        if self._sd > 0.0:
            z = self._rng.standard_normal(n)
            # w_k = a w_{k−1} + sd z_k, closed form a^k (w_0 + Σ_{j ≤ k} sd z_j a^{−j}); a^{−BLOCK} ≤ e^10
            pw = self._a ** np.arange(1, n + 1)
            walk = pw * (w0 + np.cumsum(self._sd * z / pw))
        else:
            walk = np.zeros(n)
        k_last = self._k0 + len(self._phase) - 1
        t_mid = (k_last + np.arange(n) + 0.5) * GRID_S
        w_prev = np.concatenate([[w0], walk[:-1]])
        hr = (cfg.heart_rate_bpm + cfg.hr_ramp_bpm_per_min * t_mid / 60.0
              + cfg.hrv_amplitude_bpm * np.sin(2.0 * math.pi * t_mid / cfg.hrv_period_s) + w_prev)
        hr = np.clip(hr, cfg.hr_min_bpm, cfg.hr_max_bpm)
        phase = p0 + np.cumsum(hr / 60.0 * GRID_S)
        self._k0 = k_last
        self._phase = np.concatenate([[p0], phase])
        self._walk = np.concatenate([[w0], walk])

    def sample(self, t_s: float) -> PhysioSample:
        """The disturbance at ``t_s``."""
        k = math.floor(t_s / GRID_S + 1e-9)
        if k < self._k0:
            raise ValueError(f"physiology: time {t_s} s precedes the current block")
        while k >= self._k0 + len(self._phase):
            self._next_block()
        j = k - self._k0
        cfg = self.cfg
        t_k = k * GRID_S
        hr = heart_rate_bpm(t_k, cfg, float(self._walk[j]))
        return motion_at(cfg, t_k, float(self._phase[j]), respiratory_phase(t_k, cfg), hr)


def trajectory(cfg: PhysiologyConfig, seed: int, t_s: np.ndarray) -> list[PhysioSample]:
    """Samples at increasing times ``t_s`` (the same realisation the twin of that seed sees)."""
    clk = PhysioClock(cfg, seed)
    return [clk.sample(float(t)) for t in t_s]




def chunk_disturbance(
    s: PhysioSample, pivot_h: np.ndarray, rest_h: np.ndarray, tangent_h: np.ndarray, n_h: list[float],
    cfg: PhysiologyConfig, lever_m: float, diameter_m: float, length_m: float,
) -> tuple[list[float], list[float], tuple[float, float, float], tuple[float, float, float]]:
    """What the twin integrates over one chunk under the disturbance ``s``: the moved pivot (m,
    H), the rotated rest direction and vessel tangent (H) and the flow torque (N m, H) on the
    tip's axis ``n_h`` along the rotated tangent."""
    piv = np.asarray(pivot_h) + s.vessel_translation_h_m
    rest = rotate(rest_h, s.vessel_rotation_h_rad)
    tan = rotate(tangent_h, s.vessel_rotation_h_rad)
    tau = flow_torque_h(np.asarray(n_h), tan, s.flow_m_s, lever_m, diameter_m, length_m,
                        cfg.blood_density_kg_m3, cfg.drag_coefficient)
    return (piv.tolist(), rest.tolist(), (float(tan[0]), float(tan[1]), float(tan[2])),
            (float(tau[0]), float(tau[1]), float(tau[2])))


__all__ = [
    "GRID_S", "PhysioClock", "PhysioSample", "PhysiologyConfig", "RhythmMotion", "chunk_disturbance", "flow_torque_h",
    "heart_rate_bpm", "motion_at", "respiratory_period_s", "respiratory_phase", "rotate", "trajectory", "waveform",
    "waveform_range",
]
