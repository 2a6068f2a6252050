"""Exposure images on the worker → loop pipe as 16-bit integers with a scale
(``control/fluoroscopy/packing.py``): the round trip is within half a quantisation step, the
worker's answer is about a quarter of its float64 bytes, and the console shows the same image."""

from __future__ import annotations

import base64
import dataclasses
import pickle

import cv2
import numpy as np
import pytest

from control.config import config_from_dict, load_config_dict
from control.fluoroscopy.display import display_frame, radiograph_u8
from control.fluoroscopy.packing import PackedImage, pack_image
from control.fluoroscopy.source import BiplaneSetup, BiplaneShot
from server.fluoro import encode_frame


def test_pack_image_round_trip_is_within_half_a_step() -> None:
    rng = np.random.default_rng(1)
    img = rng.uniform(-0.3, 9.0, (40, 40))
    img[3, 4], img[5, 6] = -0.31, 9.01                      # the range's ends
    p = pack_image(img)
    assert p.q.dtype == np.uint16 and p.q.nbytes * 4 == img.nbytes and p.shape == img.shape
    assert np.max(np.abs(p.unpack() - img)) <= 0.5 * p.scale * (1 + 1e-9)
    assert p.unpack()[3, 4] == img[3, 4] and abs(p.unpack()[5, 6] - img[5, 6]) < 1e-12
    assert np.all(pack_image(np.full((3, 3), 2.5)).unpack() == 2.5)
    with pytest.raises(ValueError):
        pack_image(np.array([[0.0, np.inf]]))


def test_worker_answer_is_packed_and_the_console_shows_the_float64_image() -> None:
    """The worker's job (``BiplaneSetup``'s, run here) answers with packed images, and the PNG
    the console draws (``server.fluoro.encode_frame`` of ``display_frame``, shown as is by
    ``web/js/fluoro.js``) is the float64 image's radiograph within one grey level.  Oracle: a
    second C-arm of the same seed exposing the same shots in float64 (the same noise draws): a
    whole-detector search, then a ROI exposure."""
    from control.backend import build_backend

    d = load_config_dict()
    d["loop"]["pose_source"] = "fluoroscopy"
    d.setdefault("safety", {})["pose_loss_ms"] = 200.0
    be = build_backend(config_from_dict(d), seed=4, realtime=False, preset="water")
    try:
        src = be.pose                                           # in process: float64 exposures
        t = 0.1
        be.clock.sleep_until(t)
        be.twin.sync(t)
        shot = BiplaneShot(1, t, src.scene_at(t), be.twin.world_from_holder.rotation[:, 2].copy())
        setup = BiplaneSetup(src.cfg, src.magnet_length_m, 4, None)
        job, oracle = setup.build(), setup.build()
        for _search_then_roi in range(2):
            ex, ex64 = job.answer(shot), oracle.carm.expose(shot.scene, shot.forward_w, shot.t_capture_s)
            assert ex.rois == ex64.rois and ex.fit.valid and ex64.fit.valid
            assert all(isinstance(i, PackedImage) and i.q.dtype == np.uint16 for i in ex.images)
            size, size64 = len(pickle.dumps(ex)), len(pickle.dumps(ex64))
            print(f"exposure on the pipe (ROI {ex.rois[0].size} px): {size} B packed, {size64} B as float64")
            assert size < 0.3 * size64
            src.last_exposure = dataclasses.replace(ex, index=1)
            png = encode_frame(display_frame(src, 0))
            for img, img64, view in zip(ex.images, ex64.images, png["views"], strict=True):
                assert np.max(np.abs(img.unpack() - img64)) <= 0.5 * img.scale * (1 + 1e-9)
                shown = cv2.imdecode(np.frombuffer(base64.b64decode(view["png_base64"]), np.uint8),
                                     cv2.IMREAD_UNCHANGED)
                want = radiograph_u8(img64)
                assert shown.shape == want.shape
                diff = np.abs(shown.astype(int) - want.astype(int))
                print(f"  {view['name']}: grey levels differ by <= {diff.max()} in {np.mean(diff > 0):.3%} of pixels")
                assert diff.max() <= 1 and np.mean(diff > 0) < 0.05
    finally:
        be.close()
