"""Pure geometry of the 3D view: rotations, coil placement, arrow lengths, camera presets, gauges.

World frame W (metres): origin at the centre of the coil cover, z_W its normal (up in the view).
Holder frame H: the tip angles' reference (the paper's figure "Frames and tip-angle
definitions"): α is the rotation about y_H, β about x_H, the rest direction is z_H.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from control.config import Config

Z_W = np.array([0.0, 0.0, 1.0])


def frame_from_z(z: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector ``z`` (first two columns arbitrary)."""
    z = np.asarray(z, dtype=float)
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def coil_placements(cfg: Config) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, centre in W (3,) m, unit axis in W (3,)) of each coil from the calibration's sources."""
    from control.magnetics import load_mpem

    model = load_mpem(cfg.resolve(cfg.magnetics.model_file))
    t = cfg.mpem_to_world
    out = []
    for c in model.coils:
        centre = t.apply(c.positions_m.mean(axis=0))
        axis = t.apply_vector(c.directions.mean(axis=0))
        out.append((c.name, centre, axis / np.linalg.norm(axis)))
    return out


def coil_label_positions_w(centres_w: list[np.ndarray], radius_m: float, z_m: float) -> list[np.ndarray]:
    """Label anchors outside the cover: each coil's azimuth about z_W, at ``radius_m`` and height ``z_m``.

    Coils sit under the cover within ~0.15 m of its centre, so labels at the coils themselves
    crowd together on screen; pushed out radially (the coils are ~120° apart in azimuth) they
    stay one cover diameter apart."""
    out = []
    for c in centres_w:
        az = math.atan2(float(c[1]), float(c[0]))
        out.append(np.array([radius_m * math.cos(az), radius_m * math.sin(az), z_m]))
    return out


def box_edges_w(centre_w: np.ndarray, side_m: float) -> np.ndarray:
    """The 12 edges (12, 2, 3) in W (m) of an axis-aligned cube (a wireframe without face diagonals)."""
    h = side_m / 2.0
    corners = [np.array([x, y, z]) for x in (-h, h) for y in (-h, h) for z in (-h, h)]
    edges = [(a, b) for i, a in enumerate(corners) for b in corners[i + 1:]
             if int(np.count_nonzero(np.abs(a - b) > 1e-12)) == 1]
    return np.asarray(centre_w, float) + np.array(edges)


def guidewire_points(holder_w: np.ndarray, tip_w: np.ndarray, n_w: np.ndarray, lever_m: float) -> np.ndarray:
    """Spline control points in W (m) from the holder to the tip, tangent to n at the tip."""
    tip_w, n_w = np.asarray(tip_w, float), np.asarray(n_w, float)
    back = tip_w - n_w * max(lever_m, 0.005)
    d = np.linalg.norm(back - holder_w)
    if d < 1e-3:
        return np.array([tip_w - 2 * n_w * max(lever_m, 0.005), back, tip_w])
    return np.array([holder_w, 0.5 * (holder_w + back), back, tip_w])


def arrow_length_m(magnitude: float, ref: float, min_len_m: float, max_len_m: float,
                   decades: float = 2.0) -> float:
    """Drawn length of a vector arrow: logarithmic in ``magnitude`` over ``decades`` below ``ref``.

    ``magnitude`` ≥ ``ref`` draws ``max_len_m``, ``ref·10^-decades`` (or less, but > 0) draws
    ``min_len_m``; zero draws nothing (0).  The direction stays readable at any magnitude; the
    magnitude itself is printed in the legend."""
    if not (magnitude > 0.0) or not (ref > 0.0):
        return 0.0
    s = 1.0 + math.log10(magnitude / ref) / decades
    s = min(max(s, 0.0), 1.0)
    return min_len_m + (max_len_m - min_len_m) * s


def torque_world(n_w: np.ndarray, tau_body_nm: np.ndarray, r_wh: np.ndarray) -> np.ndarray:
    """τ_c in W (N m) from its body components (τx, τy): τ_W = R_WB τ_B (the paper's Sec. II, R^T τ_B)."""
    from control.frames import body_rotation_from_n

    tb = np.asarray(tau_body_nm, float)
    return body_rotation_from_n(np.asarray(n_w, float), r_wh) @ np.array([tb[0], tb[1], 0.0])


def gauge_colour(frac: float) -> tuple[int, int, int]:
    """RGB of a current gauge at |i|/limit = ``frac``: green (0) → amber (0.6) → red (≥ 0.9)."""
    f = min(max(float(frac), 0.0), 1.0)
    stops = [(0.0, (46, 160, 67)), (0.6, (230, 170, 30)), (0.9, (220, 40, 30)), (1.0, (220, 40, 30))]
    for (f0, c0), (f1, c1) in itertools.pairwise(stops):
        if f <= f1:
            w = 0.0 if f1 == f0 else (f - f0) / (f1 - f0)
            return tuple(round(a + (b - a) * w) for a, b in zip(c0, c1, strict=True))  # type: ignore[return-value]
    return stops[-1][1]


# ---------------------------------------------------------------------------- camera presets
PRESETS = ("follow", "top", "side_alpha", "side_beta")


@dataclass(frozen=True)
class CameraPose:
    """A viewer camera in W: eye position, the point looked at and the image's up direction (m)."""

    position_w: np.ndarray
    look_at_w: np.ndarray
    up_w: np.ndarray


def _horizontal(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    h = np.asarray(v, float) - Z_W * float(np.dot(v, Z_W))
    n = float(np.linalg.norm(h))
    return h / n if n > 1e-6 else fallback


def operator_axes(r_wh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(forward, left) unit horizontal vectors in W: forward is the wire's rest direction z_H
    projected on the cover plane (the operator stands behind the insertion, looking along it)."""
    r_wh = np.asarray(r_wh, float)
    fwd = _horizontal(r_wh[:, 2], np.array([1.0, 0.0, 0.0]))
    return fwd, np.cross(Z_W, fwd)


def camera_preset(name: str, tip_w: np.ndarray, r_wh: np.ndarray, distance_m: float = 0.6,
                  elevation_deg: float = 55.0, azimuth_deg: float = 35.0) -> CameraPose:
    """The camera of a view preset, looking at the tip from ``distance_m``.

    - ``follow``: the operator's side: behind the insertion (against the rest direction z_H),
      ``azimuth_deg`` to the operator's right and ``elevation_deg`` above the cover plane, so the
      tip, its arrows and the cover below read together;
    - ``top``: straight down z_W onto the tip (α, the rotation about y_H = z_W on the Navion,
      reads as a true angle), the rest direction pointing up in the image;
    - ``side_beta``: horizontal, along β's axis x_H (β reads as a true angle), from the
      operator's right;
    - ``side_alpha``: horizontal, from behind along the rest direction (α reads as the left/right
      tilt; its true-angle view is ``top`` when y_H is vertical, as on this rig).
    """
    tip = np.asarray(tip_w, float)
    fwd, left = operator_axes(r_wh)
    if name == "follow":
        el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
        d = math.cos(el) * (-math.cos(az) * fwd - math.sin(az) * left) + math.sin(el) * Z_W
        up = Z_W
    elif name == "top":
        d, up = Z_W, fwd
    elif name == "side_beta":
        d = _horizontal(np.asarray(r_wh, float)[:, 0], -left)
        if float(np.dot(d, -left)) < 0:
            d = -d
        up = Z_W
    elif name == "side_alpha":
        d, up = -fwd, Z_W
    else:
        raise ValueError(f"unknown camera preset {name!r}; one of {', '.join(PRESETS)}")
    return CameraPose(tip + distance_m * d, tip.copy(), np.asarray(up, float))


# ---------------------------------------------------------------------------- headroom ring, steer sphere
def headroom_ring_segments(tip_w: np.ndarray, directions_w: np.ndarray, torque_nm: np.ndarray,
                           m_per_nm: float) -> np.ndarray:
    """The headroom ring (D, 2, 3) in W (m): the closed polyline through ``tip + m_per_nm·τ_j·û_j``
    (``û_j`` the headroom's unit directions ⟂ n, ``τ_j`` the largest torque along each, N m),
    drawn to scale: the radius along each direction is proportional to the realisable torque."""
    r_m = m_per_nm * np.asarray(torque_nm, float)
    pts = np.asarray(tip_w, float) + r_m[:, None] * np.asarray(directions_w, float)
    return np.stack([pts, np.roll(pts, -1, axis=0)], axis=1)


def ring_scale_m_per_nm(tau_ref_nm: float, radius_ref_m: float) -> float:
    """Metres of ring radius per N m: ``tau_ref_nm`` draws ``radius_ref_m``."""
    if not (tau_ref_nm > 0.0 and radius_ref_m > 0.0):
        raise ValueError("the ring's reference torque and radius must be > 0")
    return radius_ref_m / tau_ref_nm


def ray_sphere_direction(origin_w: np.ndarray, ray_w: np.ndarray, centre_w: np.ndarray, radius_m: float,
                         prefer_w: np.ndarray | None = None) -> np.ndarray:
    """Unit direction from the sphere's centre to where a pointer ray meets the sphere.

    Of the ray's two intersections, the one whose direction is closer to ``prefer_w`` (the tip
    direction: seen from behind the tip, the point under the pointer on the sphere's far side),
    else the first in front of the origin.  A ray that misses takes the sphere's point nearest to
    the ray (on its silhouette), so a drag that slides off the sphere steers along its rim."""
    o, c = np.asarray(origin_w, float), np.asarray(centre_w, float)
    d = np.asarray(ray_w, float)
    d = d / np.linalg.norm(d)
    oc = o - c
    t_mid = -float(d @ oc)                      # the ray's closest approach to the centre
    miss2 = float(oc @ oc) - t_mid * t_mid      # squared distance of that approach
    if miss2 < radius_m * radius_m:
        half = math.sqrt(radius_m * radius_m - miss2)
        hits = [oc + t * d for t in (t_mid - half, t_mid + half) if t >= 0.0]
        if not hits:                            # the sphere is behind the origin
            hits = [oc + t_mid * d]
        if prefer_w is not None:
            pw = np.asarray(prefer_w, float)
            v = max(hits, key=lambda h: float(h @ pw))
        else:
            v = hits[0]
    else:
        v = oc + t_mid * d
    return v / np.linalg.norm(v)
