"""``emns track``: stereo tip tracking of an image pair or of a recorded stereo video.

    emns track --cameras CAMERAS.yaml --left L.png --right R.png \\
               --background-left BL.png --background-right BR.png
        → JSON: p_m (holder frame H), n, valid, reprojection_px, reason (+ p_w_m, n_w in W
          through the configured holder registration)
    emns track --video-left A.mp4 --video-right B.mp4 --background-left BL.png \\
               --background-right BR.png --out poses.csv [--rate-hz 100]
        → one CSV row per frame pair (tqdm progress bar)

``CAMERAS.yaml`` has entries ``left`` and ``right`` (``width, height, K, dist, R, t``, holder →
camera, metres); without ``--cameras`` the configuration's ``cameras:`` section is used.
Video sources may also be image sequences (``left_%05d.png``).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    from server.cli import add_config_arg

    p = sub.add_parser("track", help="track the tip in a stereo image pair or a recorded stereo video")
    add_config_arg(p)
    p.add_argument("--cameras", type=Path, default=None, help="CAMERAS.yaml (left/right calibrations)")
    p.add_argument("--left", type=Path, help="left image")
    p.add_argument("--right", type=Path, help="right image")
    p.add_argument("--video-left", type=str, help="left video file or image sequence pattern")
    p.add_argument("--video-right", type=str, help="right video file or image sequence pattern")
    p.add_argument("--background-left", type=Path, required=True, help="empty left frame (reference)")
    p.add_argument("--background-right", type=Path, required=True, help="empty right frame (reference)")
    p.add_argument("--out", type=Path, default=None, help="CSV of poses (video mode)")
    p.add_argument("--rate-hz", type=float, default=None, help="recording frame rate (default: cameras.rate_hz)")
    p.set_defaults(func=run)


CSV_COLUMNS = ["index", "t_capture_s", "valid", "reason", "p_x_m", "p_y_m", "p_z_m", "n_x", "n_y", "n_z",
               "reprojection_px", "length_m"]


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except (ValueError, OSError) as exc:
        print(f"emns track: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    import numpy as np

    from control.config import load_config
    from control.devices import StereoFrame
    from control.tracking.camera_model import StereoCalibration
    from control.tracking.drivers import OpenCVStereoCamera, read_grey
    from control.tracking.tracker import StereoTracker

    cfg = load_config(args.config)
    calib = StereoCalibration.from_yaml(args.cameras) if args.cameras else StereoCalibration.from_config(cfg.cameras)
    tracker = StereoTracker(calib, cfg.tracking)
    tracker.set_background(read_grey(args.background_left), read_grey(args.background_right))
    images = args.left is not None or args.right is not None
    video = args.video_left is not None or args.video_right is not None
    if images == video:
        raise ValueError("give either --left/--right images or --video-left/--video-right recordings")

    if images:
        if args.left is None or args.right is None:
            raise ValueError("both --left and --right are needed")
        m = tracker.track(StereoFrame(read_grey(args.left), read_grey(args.right), 0.0, 0))
        out = {"p_m": [float(x) for x in m.p_h_m], "n": [float(x) for x in m.n_h], "valid": m.valid,
               "reprojection_px": float(m.reprojection_px), "reason": m.reason, "length_m": m.length_m}
        t = cfg.world_from_holder
        out["p_w_m"] = [float(x) for x in t.apply(m.p_h_m)]
        out["n_w"] = [float(x) for x in t.apply_vector(m.n_h)]
        print(json.dumps(out, allow_nan=True))
        return 0

    from tqdm import tqdm

    if args.video_left is None or args.video_right is None:
        raise ValueError("both --video-left and --video-right are needed")
    if args.out is None:
        raise ValueError("--out poses.csv is needed with video input")
    for v in (args.video_left, args.video_right):
        if "%" not in v and not Path(v).exists():
            raise ValueError(f"no such video {v}")
    cam = OpenCVStereoCamera(cfg.cameras, left=args.video_left, right=args.video_right, rate_hz=args.rate_hz)
    status = cam.connect()
    if not status.ok:
        raise ValueError(status.message)
    n_valid = n_total = 0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with args.out.open("w", newline="") as fh, tqdm(total=cam.frame_count(), unit="pair") as bar:
            w = csv.writer(fh)
            w.writerow(CSV_COLUMNS)
            while (frame := cam.read_next()) is not None:
                m = tracker.track(frame)
                w.writerow([m.index, f"{m.t_capture_s:.6f}", int(m.valid), m.reason,
                            *(f"{x:.9g}" for x in np.concatenate([m.p_h_m, m.n_h])),
                            f"{m.reprojection_px:.4g}", f"{m.length_m:.6g}"])
                n_total += 1
                n_valid += int(m.valid)
                bar.update(1)
    finally:
        cam.close()
    print(json.dumps({"frames": n_total, "valid": n_valid, "out": str(args.out)}))
    return 0
