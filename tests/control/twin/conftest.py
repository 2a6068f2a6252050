"""Helpers for the twin tests: a pinv torque allocation with the TRUE model and lever arm (an
independent evaluation of the physics the twin simulates), the ideal twin's configuration
(truth = what the controller assumes, config/overlays/ideal_twin.yaml) and a sine fit."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import CONFIG_DIR, Config, load_config
from control.magnetics import MpemModel, allocation_matrix, load_mpem
from control.twin.system import TwinSystem


@pytest.fixture(scope="session")
def truth(config: Config) -> MpemModel:
    return load_mpem(config.resolve(config.twin.truth_model_file))


@pytest.fixture(scope="session")
def ideal_config() -> Config:
    """The ideal twin: no field mismatch, the controller's lever arm, no friction, no wall, no
    delivered-current error (the linear oracles hold exactly)."""
    return load_config([CONFIG_DIR / "overlays" / "ideal_twin.yaml"])


def allocation_w(system: TwinSystem, model: MpemModel, lever_m: float | None = None) -> np.ndarray:
    """Λ (3, C) at the twin's TRUE pose, mapping currents to τ_c in W (N m per A), with the
    twin's TRUE lever arm unless ``lever_m`` is given."""
    cfg = system.cfg
    p_w, n_w = system.true_tip_pose_w()
    t = cfg.mpem_to_world
    lam_m = allocation_matrix(t.inverse().apply_vector(n_w), t.inverse().apply(p_w), model, cfg.tip.m_abs_am2,
                              system.lever_m if lever_m is None else lever_m)
    return t.rotation @ lam_m


def body_rotation_h(n_h: np.ndarray) -> np.ndarray:
    """R_HB of a direction through its tip angles (α about y, β about x)."""
    a = np.arctan2(n_h[0], n_h[2])
    b = np.arcsin(-n_h[1])
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    ry = np.array([[ca, 0, sa], [0, 1, 0], [-sa, 0, ca]])
    rx = np.array([[1, 0, 0], [0, cb, -sb], [0, sb, cb]])
    return ry @ rx


def pinv_currents_for_body_torque(system: TwinSystem, model: MpemModel, tau_b: np.ndarray) -> np.ndarray:
    """Currents realising the body-frame torque τ_B (x: β direction, y: α direction) now."""
    _, n_w = system.true_tip_pose_w()
    r_wh = system.world_from_holder.rotation
    r_wb = r_wh @ body_rotation_h(r_wh.T @ n_w)
    return np.linalg.pinv(allocation_w(system, model)) @ (r_wb @ tau_b)


def fit_sines(t: np.ndarray, y: np.ndarray, f_hz: np.ndarray) -> np.ndarray:
    """Least-squares complex amplitudes Y_k of y ≈ c + Σ Re(Y_k e^{j2πf_k t})."""
    cols = [np.ones_like(t)]
    for f in f_hz:
        cols += [np.cos(2 * np.pi * f * t), -np.sin(2 * np.pi * f * t)]
    coef, *_ = np.linalg.lstsq(np.stack(cols, axis=1), y, rcond=None)
    return coef[1::2] + 1j * coef[2::2]
