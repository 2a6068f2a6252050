"""The 3D view's pure parts against independent oracles: quaternion algebra, the tip-angle
definitions of control.frames (n_from_angles), closed forms, and a real viser server fed frames."""

from __future__ import annotations

import colorsys
import itertools
import math

import numpy as np
import pytest

from control.config import load_config
from control.frames import n_from_angles
from control.frames import quaternion_wxyz as wxyz_from_matrix
from server.view3d.frame import view_frame
from server.view3d.geometry import (
    Z_W,
    arrow_length_m,
    box_edges_w,
    camera_preset,
    coil_label_positions_w,
    gauge_colour,
    headroom_ring_segments,
    ray_sphere_direction,
    ring_scale_m_per_nm,
    torque_world,
)
from server.view3d.legend import legend_html, ring_legend_html

CFG = load_config()
R_WH = np.asarray(CFG.world_from_holder.rotation, float)
TIP = np.array([0.0, 0.0, 0.437])


def _rotate(wxyz, v):
    """v rotated by the unit quaternion q: q v q* (Hamilton product, independent of any matrix)."""
    w, x, y, z = wxyz
    u = np.array([x, y, z])
    return 2 * np.dot(u, v) * u + (w * w - np.dot(u, u)) * v + 2 * w * np.cross(u, v)


def test_quaternion_of_random_rotations_rotates_like_the_matrix() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        q, _r = np.linalg.qr(rng.normal(size=(3, 3)))
        q *= np.sign(np.linalg.det(q))
        v = rng.normal(size=3)
        assert np.allclose(_rotate(wxyz_from_matrix(q), v), q @ v, atol=1e-12)


def test_arrow_length_is_logarithmic_between_its_bounds() -> None:
    ref, lo, hi = 1e-2, 0.02, 0.07
    assert arrow_length_m(0.0, ref, lo, hi) == 0.0
    assert arrow_length_m(math.nan, ref, lo, hi) == 0.0
    assert arrow_length_m(ref, ref, lo, hi) == pytest.approx(hi)
    assert arrow_length_m(10 * ref, ref, lo, hi) == pytest.approx(hi)
    assert arrow_length_m(ref / 100, ref, lo, hi) == pytest.approx(lo)
    assert arrow_length_m(ref / 1e4, ref, lo, hi) == pytest.approx(lo)
    assert arrow_length_m(ref / 10, ref, lo, hi) == pytest.approx((lo + hi) / 2)   # one of two decades
    mags = np.logspace(-5, -1, 50)
    lengths = [arrow_length_m(m, ref, lo, hi) for m in mags]
    assert all(b >= a for a, b in itertools.pairwise(lengths))


def test_torque_in_world_is_the_body_torque_rotated() -> None:
    # at α = β = 0 the body frame is the holder frame: τ_W = R_WH (τx, τy, 0)
    tb = np.array([3e-6, -2e-6])
    assert np.allclose(torque_world(R_WH[:, 2], tb, R_WH), R_WH @ np.array([*tb, 0.0]), atol=1e-18)
    rng = np.random.default_rng(5)
    for _ in range(50):
        n = n_from_angles(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), R_WH)
        t = torque_world(n, tb, R_WH)
        assert abs(float(np.dot(t, n))) < 1e-15                     # no torque about the dipole axis
        assert np.linalg.norm(t) == pytest.approx(np.linalg.norm(tb), rel=1e-12)


def _image_angle_deg(pose, v_w: np.ndarray) -> float:
    """Angle (deg) of a direction in the image of a camera pose (x right, y up)."""
    f = pose.look_at_w - pose.position_w
    f /= np.linalg.norm(f)
    right = np.cross(f, pose.up_w)
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    return math.degrees(math.atan2(float(v_w @ up), float(v_w @ right)))


@pytest.mark.parametrize("angle_deg", [-25.0, -8.0, 0.0, 12.0, 30.0])
def test_true_angle_presets_show_alpha_and_beta_as_drawn_angles(angle_deg: float) -> None:
    a = math.radians(angle_deg)
    top = camera_preset("top", TIP, R_WH)
    side_b = camera_preset("side_beta", TIP, R_WH)
    rest_top, rest_side = _image_angle_deg(top, n_from_angles(0, 0, R_WH)), _image_angle_deg(side_b, R_WH[:, 2])
    # α (about y_H = z_W here) is seen face-on from the top, β (about x_H) from side β
    d_alpha = _image_angle_deg(top, n_from_angles(a, 0.0, R_WH)) - rest_top
    d_beta = _image_angle_deg(side_b, n_from_angles(0.0, a, R_WH)) - rest_side
    assert abs(abs(d_alpha) - abs(angle_deg)) < 1e-9
    assert abs(abs(d_beta) - abs(angle_deg)) < 1e-9


def test_presets_look_at_the_tip_from_the_operator_side() -> None:
    for name in ("follow", "top", "side_alpha", "side_beta"):
        p = camera_preset(name, TIP, R_WH, distance_m=0.6)
        assert np.allclose(p.look_at_w, TIP)
        assert np.linalg.norm(p.position_w - TIP) == pytest.approx(0.6)
        assert abs(float(np.dot(p.up_w, (p.position_w - TIP) / 0.6))) < 0.99     # up not along the view
    follow = camera_preset("follow", TIP, R_WH)
    d = follow.position_w - TIP
    assert d @ Z_W > 0                                   # from above the cover plane
    assert d @ R_WH[:, 2] < 0                            # from behind the insertion (rest direction z_H)
    with pytest.raises(ValueError, match="unknown camera preset"):
        camera_preset("oblique", TIP, R_WH)


def test_coil_labels_sit_apart_outside_the_coils() -> None:
    centres = [np.array([0.014, 0.047, -0.13]), np.array([-0.108, -0.057, -0.12]), np.array([0.051, -0.047, -0.1])]
    labels = coil_label_positions_w(centres, 0.2, 0.0)
    for c, lab in zip(centres, labels, strict=True):
        assert np.hypot(lab[0], lab[1]) == pytest.approx(0.2) and lab[2] == 0.0
        assert math.atan2(lab[1], lab[0]) == pytest.approx(math.atan2(c[1], c[0]))
    gaps = [np.linalg.norm(labels[i] - labels[j]) for i in range(3) for j in range(i + 1, 3)]
    assert min(gaps) > 0.2


def test_box_edges_are_the_twelve_cube_edges() -> None:
    e = box_edges_w(np.array([0.0, 0.0, 0.45]), 0.3)
    assert e.shape == (12, 2, 3)
    assert np.allclose(np.linalg.norm(e[:, 1] - e[:, 0], axis=1), 0.3)
    assert np.allclose(e.reshape(-1, 3).mean(axis=0), [0.0, 0.0, 0.45])


def test_gauge_colour_goes_green_to_red() -> None:
    g, r = gauge_colour(0.0), gauge_colour(1.0)
    assert g[1] > g[0] and r[0] > r[1]
    assert gauge_colour(0.95) == gauge_colour(2.0) == r
    hues = [colorsys.rgb_to_hsv(*(c / 255 for c in gauge_colour(f)))[0] for f in np.linspace(0, 0.9, 19)]
    assert hues[0] > 0.3 and hues[-1] < 0.02                 # green (~130°) … red (~3°)
    assert all(b <= a for a, b in itertools.pairwise(hues))


def test_view_frame_reads_telemetry_and_rejects_bad_fields() -> None:
    f = view_frame({"seq": 3, "t": 1.5, "tip": {"p": [0, 0, 0.4], "n": [2, 0, 0]}, "field": {"b": [1e-3, 0, 0]},
                    "torque": {"cmd_body_nm": [1e-6, 0]}, "currents": {"cmd": [1.0, -2.0, 3.0], "limit": 40.0}}, 45.0)
    assert np.allclose(f.tip_n_w, [1, 0, 0]) and f.limit_a == 40.0 and list(f.currents_a) == [1.0, -2.0, 3.0]
    bad = view_frame({"tip": {"p": [0, None, 0], "n": [0, 0, 0]}, "field": {"b": "x"},
                      "currents": {"cmd": [None, math.nan], "limit": -1}}, 45.0)
    assert bad.tip_p_w is None and bad.tip_n_w is None and np.allclose(bad.b_w_t, 0)
    assert list(bad.currents_a) == [0.0, 0.0] and bad.limit_a == 45.0
    assert view_frame({}, 45.0).tip_p_w is None


def test_legend_shows_magnitudes_and_gauges() -> None:
    h = legend_html(3.14159, 0.5, [44.0, -10.0, 0.0], 45.0, ["coil 0", "<b>", "coil 2"], [(1, 2, 3)] * 3,
                    {"n": (1, 1, 1), "b": (2, 2, 2), "tau": (3, 3, 3)}, 3.0)
    assert "3.14 mT" in h and "0.50 µN m" in h and "+44.0 / 45 A" in h and "-10.0 / 45 A" in h
    assert "&lt;b&gt;" in h                                  # names are escaped
    assert "width:98%" in h and "width:22%" in h             # |i| / limit


def test_viser_view_draws_frames_off_a_real_server() -> None:
    """A real ViserView on a free port draws frames without touching anything but the scene."""
    from server.view3d import ViserView

    frames = []
    view = ViserView(CFG, lambda: frames[-1] if frames else None, port=0)
    try:
        n = n_from_angles(0.2, -0.1, R_WH)
        for k in range(5):
            view.update({"seq": k, "t": 0.1 * k, "tip": {"p": list(TIP + 0.001 * k * n), "n": list(n)},
                         "field": {"b": [2e-3, 0.0, 1e-3]}, "torque": {"cmd_body_nm": [2e-6, 1e-6]},
                         "currents": {"cmd": [40.0, -5.0, 0.0], "limit": 45.0}}, now_s=0.2 * k)
        assert view.updates == 5
        pts = np.asarray(view._b_arrow.points)[0]
        d = pts[1] - pts[0]
        assert np.allclose(d / np.linalg.norm(d), np.array([2, 0, 1]) / math.sqrt(5), atol=1e-6)
        assert np.allclose(pts[0], TIP + 0.004 * n, atol=1e-6)
        t = np.asarray(view._tau_arrow.points)[0]
        assert abs(float(np.dot(t[1] - t[0], n))) < 1e-6                      # τ ⟂ n
        trail = np.asarray(view._trail_line.points)
        assert np.allclose(trail[-1, 1], TIP + 0.004 * n + 0.05 * n, atol=1e-6)   # newest direction sample
        assert "+40.0 / 45 A" in view._legend.content
    finally:
        view.stop()


def _headroom_frame(n: np.ndarray, tip: np.ndarray, seq: int = 0) -> dict:
    """A telemetry frame with the headroom that control.headroom computes at this pose (Λ of the
    real Navion calibration), directions at the body frame's polar angles."""
    from control.frames import angles_from_n, body_rotation
    from control.headroom import headroom_at_pose
    from control.magnetics import allocation_matrix, load_mpem

    model = load_mpem(CFG.resolve(CFG.magnetics.model_file))
    w2m = CFG.mpem_to_world.inverse()
    lam_m = allocation_matrix(w2m.apply_vector(n), w2m.apply(tip), model, CFG.tip.m_abs_am2, CFG.tip.lever_m)
    a, b = angles_from_n(n, R_WH)
    hr = headroom_at_pose(lam_m, body_rotation(a, b, R_WH), CFG.mpem_to_world.rotation, 45.0)
    return {"seq": seq, "t": 0.1 * seq, "tip": {"p": list(tip), "n": list(n)}, "field": {"b": [2e-3, 0.0, 1e-3]},
            "torque": {"cmd_body_nm": [2e-6, 1e-6]}, "currents": {"cmd": [40.0, -5.0, 0.0], "limit": 45.0},
            "headroom": {"t": 0.1 * seq, "directions_w": hr.directions.tolist(),
                         "torque_max_nm": hr.torque_max_nm.tolist(),
                         "torque_max_pinv_nm": hr.torque_max_pinv_nm.tolist(),
                         "coil_margin_a": hr.coil_margin_a.tolist()}}


def test_headroom_ring_is_a_closed_polyline_to_scale() -> None:
    rng = np.random.default_rng(7)
    n = n_from_angles(0.3, -0.2, R_WH)
    e1 = np.cross(n, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    th = np.arange(36) * (2 * math.pi / 36)
    u = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2
    tau = rng.uniform(2e-6, 1.5e-5, 36)
    k = ring_scale_m_per_nm(1e-5, 0.04)
    assert k == pytest.approx(4000.0)
    seg = headroom_ring_segments(TIP, u, tau, k)
    assert seg.shape == (36, 2, 3)
    assert np.allclose(seg[1:, 0], seg[:-1, 1]) and np.allclose(seg[0, 0], seg[-1, 1])     # closed
    r = seg[:, 0] - TIP
    assert np.allclose(np.linalg.norm(r, axis=1), 4000.0 * tau)                          # radius ∝ torque
    assert np.abs(r @ n).max() < 1e-12                                                   # in the plane ⟂ n
    assert np.allclose(r / np.linalg.norm(r, axis=1)[:, None], u)
    with pytest.raises(ValueError):
        ring_scale_m_per_nm(0.0, 0.04)


def _ray_hits_brute_force(o: np.ndarray, d: np.ndarray, c: np.ndarray, rad: float) -> list[np.ndarray]:
    """Points of the ray at distance ``rad`` from c, by sign changes on a fine grid (then bisection)."""
    d = d / np.linalg.norm(d)
    ts = np.linspace(0.0, 3.0, 30001)
    f = np.linalg.norm(o + ts[:, None] * d - c, axis=1) - rad
    out = []
    for k in np.nonzero(np.sign(f[:-1]) != np.sign(f[1:]))[0]:
        lo, hi = ts[k], ts[k + 1]
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if np.sign(np.linalg.norm(o + mid * d - c) - rad) == np.sign(f[k]):
                lo = mid
            else:
                hi = mid
        out.append((o + lo * d - c) / rad)
    return out


def test_ray_sphere_direction_against_brute_force() -> None:
    rng = np.random.default_rng(11)
    c, rad = np.array([0.01, -0.02, 0.4]), 0.05
    for _ in range(60):
        o = c + rng.normal(size=3) * 0.5
        if np.linalg.norm(o - c) < 0.1:
            continue
        w = rng.normal(size=3)
        target = c + rng.uniform(0.0, 0.045) * w / np.linalg.norm(w)     # rays through the sphere's inside
        d = (target - o) * rng.uniform(0.5, 3.0)
        hits = _ray_hits_brute_force(o, d, c, rad)
        assert len(hits) == 2
        prefer = rng.normal(size=3)
        want = max(hits, key=lambda h: float(h @ prefer))
        assert np.allclose(ray_sphere_direction(o, d, c, rad, prefer_w=prefer), want, atol=1e-7)
        assert np.allclose(ray_sphere_direction(o, d, c, rad), hits[0], atol=1e-7)    # the nearer one
    # a ray that misses: the direction of its closest approach (brute force along the ray)
    o, d = np.array([0.2, 0.0, 0.4]), np.array([-1.0, 0.2, 0.5])
    assert not _ray_hits_brute_force(o, d, c, rad)
    ts = np.linspace(0.0, 1.0, 200001)
    pts = o + ts[:, None] * (d / np.linalg.norm(d))
    near = pts[np.argmin(np.linalg.norm(pts - c, axis=1))]
    assert np.allclose(ray_sphere_direction(o, d, c, rad, prefer_w=d), (near - c) / np.linalg.norm(near - c),
                       atol=1e-5)


def test_view_frame_reads_the_headroom_and_rejects_a_bad_one() -> None:
    f = view_frame(_headroom_frame(n_from_angles(0.1, 0.05, R_WH), TIP), 45.0)
    assert f.headroom is not None and f.headroom.directions_w.shape == (36, 3)
    assert (f.headroom.torque_max_nm >= f.headroom.torque_max_pinv_nm - 1e-15).all()
    for bad in ({"directions_w": [[1, 0, 0]] * 36, "torque_max_nm": [1e-5] * 35, "torque_max_pinv_nm": [1e-5] * 36},
                {"directions_w": [[2, 0, 0]] * 36, "torque_max_nm": [1e-5] * 36, "torque_max_pinv_nm": [1e-5] * 36},
                {"directions_w": [[1, 0, 0]] * 36, "torque_max_nm": [-1.0] * 36, "torque_max_pinv_nm": [1e-5] * 36},
                None, "x"):
        assert view_frame({"headroom": bad}, 45.0).headroom is None
    h = ring_legend_html({"constrained": (0, 1, 2), "pinv": (3, 4, 5)}, 4.0, (7.61, 6.5))
    assert "1 µN m = 4.0 mm" in h and "7.61 µN m" in h and "6.50 µN m" in h
    assert "–" in ring_legend_html({"constrained": (0, 1, 2), "pinv": (3, 4, 5)}, 4.0, None)


def test_viser_view_draws_the_headroom_rings_to_scale() -> None:
    """A real ViserView: both rings around the tip, each vertex at the ring scale times the
    headroom control.headroom computed (constrained outside pinv); hidden without a headroom."""
    from server.view3d import ViserView

    view = ViserView(CFG, lambda: None, port=0)
    try:
        n = n_from_angles(0.2, -0.1, R_WH)
        frame = _headroom_frame(n, TIP)
        view.update(frame, now_s=0.0)
        k = view.ring_m_per_nm
        for key, field in (("constrained", "torque_max_nm"), ("pinv", "torque_max_pinv_nm")):
            seg = np.asarray(view._rings[key].points, float)
            r = seg[:, 0] - TIP
            assert np.allclose(np.linalg.norm(r, axis=1), k * np.array(frame["headroom"][field]), rtol=1e-5)
            assert np.abs(r @ n).max() < 1e-6 and view._rings[key].visible
        assert "least" in view._legend.content and "µN m = 6.0 mm" in view._legend.content
        view.update({**frame, "headroom": None}, now_s=1.0)
        assert not any(h.visible for h in view._rings.values())
    finally:
        view.stop()
