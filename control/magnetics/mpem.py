"""Multipole electromagnet model (MPEM) of an eMNS: field and gradient per ampere.

Per coil a list of axisymmetric sources at position ``s`` with unit axis ``z`` and
coefficients ``B_n`` (n = 1 dipole, 2 quadrupole, 3 octopole).  Each source contributes
the scalar potential ``Φ = Σ_n B_n r^-(n+1) P_n(u)``, ``r = p − s``, ``u = r̂·z`` and the
field ``b = −∇Φ`` per ampere (paper Eq. current_to_field, docs/architecture.md §2):

    b = B_n r^-(n+2) [ ((n+1) P_n(u) + u P_n'(u)) r̂ − P_n'(u) z ]

which for n = 1 is ``B_1 r^-3 (3 u r̂ − z)``.  The gradient ``G_ij = ∂b_i/∂x_j`` is
evaluated analytically (symmetric and trace-free by construction of Φ).

All positions are in the model's own MPEM frame (metres), fields in tesla per ampere.
A coil named ``Offset`` is the current-independent field (tesla, evaluated at 1 "A").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

MAX_ORDER = 3
OFFSET_COIL = "Offset"


@dataclass(frozen=True)
class CoilSources:
    """The sources of one coil: positions (S, 3) m, unit directions (S, 3), B_n coefficients (S, K)."""

    name: str
    positions_m: np.ndarray
    directions: np.ndarray
    coeffs: np.ndarray
    source_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions_m, dtype=float).reshape(-1, 3)
        dirs = np.asarray(self.directions, dtype=float).reshape(-1, 3)
        dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        co = np.asarray(self.coeffs, dtype=float)
        if co.ndim == 1:
            co = co[:, None]
        if co.shape[0] != pos.shape[0] or dirs.shape[0] != pos.shape[0]:
            raise ValueError(f"coil {self.name}: positions, directions and coefficients disagree in count")
        if co.shape[1] > MAX_ORDER:
            raise ValueError(f"coil {self.name}: order {co.shape[1]} > {MAX_ORDER} is not supported")
        names = self.source_names or tuple(f"Src_{k}" for k in range(pos.shape[0]))
        object.__setattr__(self, "positions_m", pos)
        object.__setattr__(self, "directions", dirs)
        object.__setattr__(self, "coeffs", co)
        object.__setattr__(self, "source_names", tuple(names))

    @property
    def order(self) -> int:
        return int(self.coeffs.shape[1])


@dataclass(frozen=True)
class MpemModel:
    """An MPEM field model: current-driven coils and an optional current-independent offset."""

    coils: tuple[CoilSources, ...]
    offset: CoilSources | None = None
    system_name: str = "eMNS"
    workspace_m: tuple[tuple[float, float], ...] | None = None
    _packed: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        k = max([c.order for c in self.coils] + ([self.offset.order] if self.offset else [1]))
        pos, dirs, co, owner = [], [], [], []
        for ci, c in enumerate(self.coils):
            pos.append(c.positions_m)
            dirs.append(c.directions)
            co.append(np.pad(c.coeffs, ((0, 0), (0, k - c.order))))
            owner += [ci] * c.positions_m.shape[0]
        owner_arr = np.asarray(owner, dtype=int)
        onehot = np.zeros((owner_arr.size, len(self.coils)))
        onehot[np.arange(owner_arr.size), owner_arr] = 1.0
        self._packed.update(
            pos=np.vstack(pos) if pos else np.zeros((0, 3)),
            dirs=np.vstack(dirs) if dirs else np.zeros((0, 3)),
            coeffs=np.vstack(co) if co else np.zeros((0, k)),
            onehot=onehot,
            onehot_t=np.ascontiguousarray(onehot.T),
        )

    @property
    def n_coils(self) -> int:
        return len(self.coils)

    @property
    def coil_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.coils)

    def field_gradient_per_amp(self, p_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Field (…, C, 3) T/A and gradient (…, C, 3, 3) T/(m A) of every coil at points p (…, 3) m."""
        p = np.asarray(p_m, dtype=float)
        lead = p.shape[:-1]
        pk = self._packed
        b_s, g_s = source_field_gradient(p.reshape(-1, 3), pk["pos"], pk["dirs"], pk["coeffs"])
        n = b_s.shape[0]
        b = pk["onehot_t"] @ b_s  # (C, S) @ (N, S, 3) → (N, C, 3)
        g = pk["onehot_t"] @ g_s.reshape(n, -1, 9)
        return b.reshape(*lead, self.n_coils, 3), g.reshape(*lead, self.n_coils, 3, 3)

    def actuation_matrix(self, p_m: np.ndarray) -> np.ndarray:
        """``A(p)`` (…, 8, 3): rows b (3) and g (5, paper order) per ampere of each coil."""
        b, g = self.field_gradient_per_amp(p_m)
        gf = g.reshape(*g.shape[:-2], 9)[..., _FIVE]
        return np.swapaxes(np.concatenate([b, gf], axis=-1), -1, -2)  # (…, 8, C)

    def offset_field(self, p_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Current-independent field (…, 3) T and gradient (…, 3, 3) T/m; zero without an Offset coil."""
        p = np.asarray(p_m, dtype=float)
        if self.offset is None:
            return np.zeros(p.shape), np.zeros((*p.shape, 3))
        o = self.offset
        b_s, g_s = source_field_gradient(p.reshape(-1, 3), o.positions_m, o.directions, o.coeffs)
        return b_s.sum(axis=1).reshape(p.shape), g_s.sum(axis=1).reshape(*p.shape, 3)

    def field(self, p_m: np.ndarray, currents_a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Total field b (…, 3) T and gradient (…, 3, 3) T/m at p for currents (…, C) A, offset included."""
        b_c, g_c = self.field_gradient_per_amp(p_m)
        i = np.asarray(currents_a, dtype=float)
        b0, g0 = self.offset_field(p_m)
        return np.einsum("...ci,...c->...i", b_c, i) + b0, np.einsum("...cij,...c->...ij", g_c, i) + g0


_FIVE = np.array([0, 1, 2, 4, 5])  # flat indices of G00, G01, G02, G11, G12


def gradient_five(g: np.ndarray) -> np.ndarray:
    """The paper's 5-vector ``[∂bx/∂x, ∂bx/∂y, ∂bx/∂z, ∂by/∂y, ∂by/∂z]`` of gradients (…, 3, 3)."""
    return np.stack([g[..., 0, 0], g[..., 0, 1], g[..., 0, 2], g[..., 1, 1], g[..., 1, 2]], axis=-1)


def gradient_from_five(g5: np.ndarray) -> np.ndarray:
    """Symmetric, trace-free (…, 3, 3) gradient from its 5-vector (inverse of gradient_five)."""
    g5 = np.asarray(g5, dtype=float)
    g = np.empty((*g5.shape[:-1], 3, 3))
    g[..., 0, 0] = g5[..., 0]
    g[..., 0, 1] = g[..., 1, 0] = g5[..., 1]
    g[..., 0, 2] = g[..., 2, 0] = g5[..., 2]
    g[..., 1, 1] = g5[..., 3]
    g[..., 1, 2] = g[..., 2, 1] = g5[..., 4]
    g[..., 2, 2] = -(g5[..., 0] + g5[..., 3])
    return g


def _legendre(u: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """P_n(u), P_n'(u), P_n''(u) for n = 1..order, stacked on a new last axis."""
    one = np.ones_like(u)
    p = [u, 0.5 * (3 * u**2 - 1), 0.5 * (5 * u**3 - 3 * u)][:order]
    dp = [one, 3 * u, 0.5 * (15 * u**2 - 3)][:order]
    ddp = [0 * u, 3 * one, 15 * u][:order]
    return np.stack(p, -1), np.stack(dp, -1), np.stack(ddp, -1)


def source_field_gradient(
    p_m: np.ndarray, pos_m: np.ndarray, dirs: np.ndarray, coeffs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Field (N, S, 3) and gradient (N, S, 3, 3) of S axisymmetric multipole sources at N points.

    ``coeffs`` (S, K) holds B_1..B_K.  Analytic derivative of
    ``b = B r^-(n+2) [c(u) r̂ − P_n'(u) z]`` with ``c = (n+1) P_n + u P_n'``; for a pure dipole
    (K = 1) this is ``G = 3 B_1 r^-4 [z r̂ᵀ + r̂ zᵀ + u I − 5 u r̂ r̂ᵀ]``.
    """
    r = p_m[:, None, :] - pos_m[None, :, :]  # (N, S, 3)
    rn = np.sqrt((r * r).sum(axis=-1))
    inv_r = 1.0 / rn
    rh = r * inv_r[..., None]
    u = (rh * dirs).sum(axis=-1)
    zz = np.broadcast_to(dirs, r.shape)
    if coeffs.shape[1] == 1:
        scale = coeffs[:, 0] * inv_r**3  # (N, S)
        b = scale[..., None] * (3.0 * u[..., None] * rh - zz)
        f = (3.0 * scale * inv_r)[..., None, None]
        uu = u[..., None, None]
        outer_rz = rh[..., :, None] * zz[..., None, :]
        rr = rh[..., :, None] * rh[..., None, :]
        g = f * (outer_rz + np.swapaxes(outer_rz, -1, -2) + uu * _EYE - 5.0 * uu * rr)
        return b, g
    k = coeffs.shape[1]
    P, dP, ddP = _legendre(u, k)  # (N, S, K)
    orders = np.arange(1, k + 1)
    c = (orders + 1) * P + u[..., None] * dP
    dc = (orders + 2) * dP + u[..., None] * ddP
    scale = coeffs[None] * inv_r[..., None] ** (orders + 2)  # (N, S, K)
    sc = (scale * c).sum(axis=-1)
    sdp = (scale * dP).sum(axis=-1)
    b = sc[..., None] * rh - sdp[..., None] * zz
    # Gradient pieces; du/dx_j = (z_j − u r̂_j)/r, dr̂_i/dx_j = (δ_ij − r̂_i r̂_j)/r.
    du = (zz - u[..., None] * rh) * inv_r[..., None]  # (N, S, 3)
    radial = (scale * (orders + 2) * c).sum(axis=-1)
    radial_dp = (scale * (orders + 2) * dP).sum(axis=-1)
    sdc = (scale * dc).sum(axis=-1)
    sddp = (scale * ddP).sum(axis=-1)
    rr = rh[..., :, None] * rh[..., None, :]
    g = (
        -(inv_r * radial)[..., None, None] * rr
        + (inv_r * radial_dp)[..., None, None] * zz[..., :, None] * rh[..., None, :]
        + sdc[..., None, None] * rh[..., :, None] * du[..., None, :]
        + (sc * inv_r)[..., None, None] * (_EYE - rr)
        - sddp[..., None, None] * zz[..., :, None] * du[..., None, :]
    )
    return b, g


_EYE = np.eye(3)


def _read_coil(name: str, node: dict) -> CoilSources:
    src_names = node.get("Source_List") or []
    pos, dirs, co = [], [], []
    for s in src_names:
        if s not in node:
            raise ValueError(f"MPEM coil {name}: source {s} listed but missing")
        src = node[s]
        if src.get("A_Coeff") not in (None, [], 0):
            raise ValueError(f"MPEM coil {name}/{s}: A_Coeff (interior expansion) is not supported")
        bc = src.get("B_Coeff")
        if bc is None:
            raise ValueError(f"MPEM coil {name}/{s}: B_Coeff missing")
        bc = [float(x) for x in (bc if isinstance(bc, list) else [bc])]
        pos.append([float(x) for x in src["Source_Position"]])
        dirs.append([float(x) for x in src["Source_Direction"]])
        co.append(bc)
    k = max(len(c) for c in co)
    co = [c + [0.0] * (k - len(c)) for c in co]
    return CoilSources(name, np.array(pos), np.array(dirs), np.array(co), tuple(src_names))


def load_mpem(path: str | Path) -> MpemModel:
    """Read an MPEM YAML calibration (Tesla framework layout; ``Offset`` coil optional)."""
    data = yaml.safe_load(Path(path).read_text())
    if not isinstance(data, dict) or "Coil_List" not in data:
        raise ValueError(f"{path}: not an MPEM calibration (no Coil_List)")
    coils = []
    offset = None
    for name in data["Coil_List"]:
        if name not in data:
            raise ValueError(f"{path}: coil {name} listed but missing")
        coil = _read_coil(name, data[name])
        if name == OFFSET_COIL:
            offset = coil
        else:
            coils.append(coil)
    if OFFSET_COIL in data and offset is None:
        offset = _read_coil(OFFSET_COIL, data[OFFSET_COIL])
    ws = data.get("Workspace_Dimensions")
    workspace = tuple((float(a), float(b)) for a, b in ws) if ws else None
    return MpemModel(tuple(coils), offset, str(data.get("System_Name", "eMNS")), workspace)


def _coil_node(c: CoilSources) -> dict:
    node: dict = {"Source_List": list(c.source_names)}
    for k, s in enumerate(c.source_names):
        node[s] = {
            "A_Coeff": None,
            "B_Coeff": [float(x) for x in c.coeffs[k]],
            "Source_Direction": [float(x) for x in c.directions[k]],
            "Source_Position": [float(x) for x in c.positions_m[k]],
        }
    return node


def save_mpem(model: MpemModel, path: str | Path) -> None:
    """Write the model in the same YAML layout ``load_mpem`` reads (plus an ``Offset`` coil if any)."""
    names = [*model.coil_names] + ([OFFSET_COIL] if model.offset is not None else [])
    out: dict = {"System_Name": model.system_name, "Coil_List": names}
    for c in model.coils:
        out[c.name] = _coil_node(c)
    if model.offset is not None:
        out[OFFSET_COIL] = _coil_node(model.offset)
    if model.workspace_m is not None:
        out["Workspace_Dimensions"] = [list(w) for w in model.workspace_m]
    Path(path).write_text(yaml.safe_dump(out, sort_keys=False))
