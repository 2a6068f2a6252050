"""The console's view of a fluoroscopy exposure (``control/fluoroscopy/display.py``): the overlay
(the reconstructed magnet, projected through the registration) lands on the TRUE magnet projected
with the C-arm's true placement (the independent oracle: what the renderer drew), and on the
darkest pixels of the 8-bit radiograph; an unchanged exposure costs no copy."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import config_from_dict, load_config_dict
from control.fluoroscopy.display import OPEN_GREY, display_frame, radiograph_u8


@pytest.fixture(scope="module")
def exposed():
    from control.backend import build_backend

    d = load_config_dict()
    d["loop"]["pose_source"] = "fluoroscopy"
    d.setdefault("safety", {})["pose_loss_ms"] = 200.0
    be = build_backend(config_from_dict(d), seed=4, realtime=False, preset="water")
    got = []
    for k in range(40):                                  # 0.4 s: several exposures at 15 frames/s
        be.clock.sleep_until(k * 0.01)
        m = be.pose.poll(be.clock.now())
        if m is not None:
            got.append(m)
    yield be, got
    be.close()


def test_overlay_lands_on_the_true_magnet_and_its_dark_pixels(exposed) -> None:
    be, got = exposed
    src = be.pose
    assert got and all(m.valid for m in got)
    rep = display_frame(src, 0)
    ex = src.last_exposure
    assert rep["ok"] and rep["index"] == ex.index == len(got) and rep["valid"]
    # the truth at the exposure's capture time, projected with the TRUE C-arm placement
    p_h, n_h = be.twin.true_tip_pose_holder(ex.t_capture_s)
    t = be.twin.world_from_holder
    p_w, n_w = t.apply(p_h), t.apply_vector(n_h)
    half = 0.5 * src.magnet_length_m * n_w
    ends_c = src.true_world_from_carm.inverse().apply(np.array([p_w - half, p_w + half]))
    for view, cam, roi in zip(rep["views"], src.cams, ex.rois, strict=True):
        truth_uv = cam.project(ends_c) - [roi.u0, roi.v0]
        ov = view["overlay"]
        assert np.linalg.norm(np.array(ov["back_px"]) - truth_uv[0]) < 1.5, (view["name"], ov, truth_uv)
        assert np.linalg.norm(np.array(ov["tip_px"]) - truth_uv[1]) < 1.5, (view["name"], ov, truth_uv)
        img = np.frombuffer(view["pixels"], dtype=np.uint8).reshape(view["shape"])
        assert img.shape == (roi.size, roi.size)
        # the darkest pixels (the magnet) lie on the overlaid segment
        vs, us = np.nonzero(img <= np.percentile(img, 0.5))
        a, b = np.array(ov["back_px"]), np.array(ov["tip_px"])
        ab = b - a
        s = np.clip(((np.c_[us, vs] - a) @ ab) / (ab @ ab), 0.0, 1.0)
        dist = np.linalg.norm(np.c_[us, vs] - (a + s[:, None] * ab), axis=1)
        assert np.median(dist) < 2.0, (view["name"], np.median(dist))
        assert abs(np.median(img) - OPEN_GREY) < 0.1 * OPEN_GREY           # the open field
    again = display_frame(src, rep["index"])
    assert again["ok"] and again["views"] is None and again["index"] == rep["index"]


def test_radiograph_is_the_transmitted_fraction() -> None:
    la = np.array([[0.0, np.log(2.0)], [-0.2, 10.0]])
    assert radiograph_u8(la).tolist() == [[200, 100], [244, 0]]


def test_other_pose_sources_are_refused() -> None:
    assert display_frame(object(), 0) == {"ok": False, "error": "the loop's pose source is not fluoroscopy"}
