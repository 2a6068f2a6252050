"""The viser 3D view as a person sees it, in Debian's Chromium against a real ``emns serve``.

Independent checks (none uses the view's own geometry code):
- the tip is found in the screenshot by its marker colour (magenta, used by nothing else) and
  must lie in the central third of the canvas;
- label boxes: each label's world position is read from the scene messages the browser received
  on the viser websocket, projected with the camera pose the browser itself reported
  (``ViewerCameraMessage``, OpenCV pinhole), sized with the browser's own text metrics for the
  font viser draws labels with; no two boxes on screen may overlap, nor a label the legend panel.
  The projection is validated against the pixel-found tip (and the telemetry tip position).
- headroom rings: pixels of each ring's colour lie on its vertices (from the wire, binary
  buffers decoded) projected with the browser's camera, and the vertices are the telemetry's
  headroom at the scale the legend states.
Screenshots go to docs/screenshots/ (shown in the README).
"""

from __future__ import annotations

import contextlib
import io
import math
import re
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zstandard
from PIL import Image

from tests.harness import ROOT, Server
from tests.web.conftest import ARTIFACTS, open_console

SHOTS = ROOT / "docs" / "screenshots"
SIZES = [(1280, 800), (1920, 1080)]
LABEL_FONT = '-apple-system, BlinkMacSystemFont, "Segoe UI", "Roboto", "Helvetica Neue", Arial, sans-serif'
PRESET_BUTTONS = {"follow": "Follow tip", "top": "Top", "side_alpha": "Side α", "side_beta": "Side β"}


# ---------------------------------------------------------------- the viser wire, read independently
def _decode_server_frame(payload: bytes) -> list[dict]:
    """Messages of one server → browser frame: [8 B inner size][8 B zstd size][zstd msgpack], then
    the raw binary buffers (each 8-byte aligned; their lengths in ``binaryBufferLengths``) that
    ``{"__binary_index", "dtype"}`` placeholders in the messages refer to (decoded to numpy)."""
    n_comp = int.from_bytes(payload[8:16], "little")
    inner = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(
        payload[16:16 + n_comp], max_output_size=int.from_bytes(payload[:8], "little")))
    buffers, off = [], 16 + n_comp
    for n in inner.get("binaryBufferLengths") or ():
        off += (8 - off % 8) % 8
        buffers.append(payload[off:off + n])
        off += n

    def resolve(v):
        if isinstance(v, dict):
            if "__binary_index" in v and "dtype" in v:
                return np.frombuffer(buffers[v["__binary_index"]], dtype=np.dtype(v["dtype"]))
            return {k: resolve(x) for k, x in v.items()}
        return [resolve(x) for x in v] if isinstance(v, list) else v

    return [resolve(m) for m in inner.get("messages", [])]


def _quat_rot(wxyz) -> np.ndarray:
    w, x, y, z = (float(v) for v in wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


class ViserWire:
    """Scene nodes the browser was told about and the camera it reported, from its websocket."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.nodes: dict[str, dict] = {}
        self.camera: dict | None = None
        self.decode_errors = 0

    def attach(self, page) -> None:
        page.on("websocket", self._on_ws)

    def _on_ws(self, ws) -> None:
        if f":{self.port}" not in ws.url:
            return
        ws.on("framereceived", self._received)
        ws.on("framesent", self._sent)

    def _received(self, payload) -> None:
        if not isinstance(payload, (bytes, bytearray)):
            return
        try:
            msgs = _decode_server_frame(bytes(payload))
        except Exception:
            self.decode_errors += 1
            return
        for m in msgs:
            t, name = m.get("type", ""), m.get("name")
            if not isinstance(name, str):
                continue
            node = self.nodes.setdefault(name, {"position": (0.0, 0.0, 0.0), "wxyz": (1.0, 0.0, 0.0, 0.0),
                                                "visible": True})
            if t == "RemoveSceneNodeMessage":
                self.nodes.pop(name, None)
            elif t == "SetPositionMessage":
                node["position"] = tuple(m["position"])
            elif t == "SetOrientationMessage":
                node["wxyz"] = tuple(m["wxyz"])
            elif t == "SetSceneNodeVisibilityMessage":
                node["visible"] = bool(m["visible"])
            elif t == "SceneNodeUpdateMessage":
                node.setdefault("props", {}).update(m.get("updates") or {})
            elif t.endswith("Message") and "props" in m:
                node["type"], node["props"] = t, dict(m["props"])

    def _sent(self, payload) -> None:
        if not isinstance(payload, (bytes, bytearray)):
            return
        with contextlib.suppress(Exception):
            m = msgspec.msgpack.decode(bytes(payload))
            if isinstance(m, dict) and m.get("type") == "ViewerCameraMessage":
                self.camera = m

    def world(self, name: str) -> tuple[np.ndarray, bool]:
        """World position of a node and whether it and all its ancestors are visible."""
        parts = name.strip("/").split("/")
        r, t, vis = np.eye(3), np.zeros(3), True
        for k in range(1, len(parts) + 1):
            node = self.nodes.get("/" + "/".join(parts[:k]))
            if node is None:
                continue
            t = t + r @ np.asarray(node["position"], float)
            r = r @ _quat_rot(node["wxyz"])
            vis = vis and node["visible"]
        return t, vis

    def labels(self) -> list[tuple[str, str, np.ndarray, dict]]:
        out = []
        for name, node in self.nodes.items():
            if node.get("type") == "LabelMessage":
                p, vis = self.world(name)
                if vis and node["props"].get("text"):
                    out.append((name, node["props"]["text"], p, node["props"]))
        return out


def project(cam: dict, p_w: np.ndarray) -> tuple[float, float, float]:
    """(u, v) CSS px in the canvas and depth (m) of a world point, OpenCV pinhole of the browser's camera."""
    r_wc = _quat_rot(cam["wxyz"])
    pc = r_wc.T @ (np.asarray(p_w, float) - np.asarray(cam["position"], float))
    h, w = float(cam["image_height"]), float(cam["image_width"])
    f = (h / 2.0) / math.tan(float(cam["fov"]) / 2.0)
    z = float(pc[2])
    if z <= 1e-6:
        return math.nan, math.nan, z
    return w / 2.0 + f * pc[0] / z, h / 2.0 + f * pc[1] / z, z


# ---------------------------------------------------------------- screen checks
def magenta_centroid(png: bytes) -> tuple[float, float, int]:
    """Centroid (x, y) px and count of the tip marker's pixels (magenta: high R and B, low G)."""
    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    m = (a[..., 0] > 150) & (a[..., 2] > 150) & (a[..., 1] < 90) & (np.abs(a[..., 0] - a[..., 2]) < 70)
    ys, xs = np.nonzero(m)
    if len(xs) == 0:
        return math.nan, math.nan, 0
    return float(xs.mean()), float(ys.mean()), len(xs)


RING_HUE_DEG = {"constrained": (150.0, 185.0), "pinv": (258.0, 288.0)}   # view.py RING_COLOURS, as drawn


def ring_pixels(png: bytes) -> dict[str, np.ndarray]:
    """(x, y) px of each headroom ring's colour in a screenshot, by hue (the renderer's colour
    management lightens the configured RGB; nothing else in the scene has these hues)."""
    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(float) / 255.0
    mx, mn = a.max(axis=2), a.min(axis=2)
    r, g, b = a[..., 0], a[..., 1], a[..., 2]
    c = np.where(mx - mn > 0, mx - mn, 1.0)
    hue = np.where(mx == r, ((g - b) / c) % 6.0, np.where(mx == g, (b - r) / c + 2.0, (r - g) / c + 4.0)) * 60.0
    ok = (mx > 0.5) & ((mx - mn) / np.maximum(mx, 1e-9) > 0.25)
    return {k: np.argwhere(ok & (hue >= lo) & (hue <= hi))[:, ::-1].astype(float)
            for k, (lo, hi) in RING_HUE_DEG.items()}


def check_ring(png: bytes, wire: ViserWire, cam: dict, scale_x: float, scale_y: float, legend_text: str,
               headroom: dict) -> dict:
    """Both rings are drawn where the wire's ring vertices project (the pixels of each colour
    lie within 6 px of its projected polygon), and the vertices are the telemetry's headroom at
    the scale the legend states (mm of radius per µN m, within the 3 digits it prints)."""
    m = re.search(r"1 µN m = ([0-9.]+) mm", legend_text)
    assert m, f"no ring scale in the legend: {legend_text!r}"
    mm_per_un_m = float(m.group(1))
    px = ring_pixels(png)
    out = {}
    for key, field in (("constrained", "torque_max_nm"), ("pinv", "torque_max_pinv_nm")):
        node = wire.nodes.get(f"/headroom/{key}")
        assert node is not None and node["visible"], f"ring {key} not on the wire"
        seg = np.asarray(node["props"]["points"], float).reshape(-1, 2, 3)
        centre, _ = wire.world("/tip")
        radii_mm = np.linalg.norm(seg[:, 0] - centre, axis=1) * 1e3
        want = np.asarray(headroom[field], float) * 1e6 * mm_per_un_m
        # the wire's tip and ring are from one period; the legend's scale has 3 digits
        assert np.allclose(radii_mm, want, rtol=0.03, atol=0.3), f"ring {key}: {radii_mm[:4]} vs {want[:4]} mm"
        uv = np.array([project(cam, p)[:2] for p in seg[:, 0]]) * [scale_x, scale_y]
        pts = px[key]
        assert len(pts) >= 40, f"ring {key}: only {len(pts)} pixels of its colour drawn"
        # distance of each coloured pixel to the projected polygon's edges
        a, b = uv, np.roll(uv, -1, axis=0)
        ab = b - a
        t = np.clip(((pts[:, None, :] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-9), 0, 1)
        d = np.linalg.norm(pts[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=-1).min(axis=1)
        near = float(np.mean(d <= 6.0))
        assert near >= 0.9, f"ring {key}: only {near:.0%} of its pixels near the projected ring"
        out[key] = (len(pts), float(radii_mm.min()), float(radii_mm.max()))
    return out


def label_boxes(frame, wire: ViserWire, cam: dict, scale_x: float, scale_y: float) -> list[tuple[str, tuple]]:
    """Screen boxes (x0, y0, x1, y1) CSS px of the labels in front of the camera and inside the canvas."""
    labels = wire.labels()
    metrics = frame.evaluate(
        """([texts, font]) => { const c = document.createElement("canvas").getContext("2d");
             return texts.map(([t, px]) => { c.font = `${px}px ${font}`; const m = c.measureText(t);
               return [m.width, m.fontBoundingBoxAscent + m.fontBoundingBoxDescent]; }); }""",
        [[[t, 12.0 * float(p.get("font_screen_scale", 1.0))] for _, t, _, p in labels], LABEL_FONT])
    w_img, h_img = float(cam["image_width"]), float(cam["image_height"])
    boxes = []
    for (name, _text, p_w, props), (tw, lh) in zip(labels, metrics, strict=True):
        u, v, z = project(cam, p_w)
        if not (z > 0 and 0 <= u <= w_img and 0 <= v <= h_img):
            continue
        pad = 0.2 * lh
        bw, bh = tw + pad, lh + pad
        vert, _, horiz = str(props.get("anchor", "top-left")).partition("-")
        x0 = u - {"left": 0.0, "center": bw / 2, "right": bw}.get(horiz or "center", bw / 2)
        y0 = v - {"top": 0.0, "center": bh / 2, "bottom": bh}.get(vert, bh / 2)
        boxes.append((name, (x0 * scale_x, y0 * scale_y, (x0 + bw) * scale_x, (y0 + bh) * scale_y)))
    return boxes


def overlap(a: tuple, b: tuple) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def shoot(page, canvas) -> bytes:
    """PNG of the canvas (a clip of the page: a canvas that redraws is never 'stable' for Playwright)."""
    box = canvas.bounding_box()
    return page.screenshot(clip={k: box[k] for k in ("x", "y", "width", "height")})


def check_view(page, frame, canvas, wire: ViserWire, server: Server, shot: Path | None, ring: bool = False) -> dict:
    """Screenshot the canvas; the tip in its central third; no overlapping labels (nor with the
    panel); with ``ring``, the headroom rings (``check_ring``)."""
    box = canvas.bounding_box()
    png = shoot(page, canvas)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "view3d_last_check.png").write_bytes(png)
    if shot is not None:
        SHOTS.mkdir(parents=True, exist_ok=True)
        shot.write_bytes(png)
    img_w, img_h = Image.open(io.BytesIO(png)).size
    cx, cy, n_px = magenta_centroid(png)
    sx, sy = img_w / box["width"], img_h / box["height"]      # CSS px → screenshot px
    assert n_px >= 12, f"tip marker not found in the view ({n_px} magenta px)"
    assert img_w / 3 <= cx <= 2 * img_w / 3 and img_h / 3 <= cy <= 2 * img_h / 3, \
        f"tip at ({cx:.0f}, {cy:.0f}) px, outside the central third of {img_w}x{img_h}"
    cam = wire.camera
    assert cam is not None, "the browser reported no camera"
    # the projection model agrees with the pixels (so the label boxes below are where they are drawn)
    tip_w = np.asarray(server.state()["tip"]["p"], float)
    u, v, _ = project(cam, tip_w)
    cam_sx, cam_sy = box["width"] / float(cam["image_width"]), box["height"] / float(cam["image_height"])
    du, dv = u * cam_sx * sx - cx, v * cam_sy * sy - cy
    assert math.hypot(du, dv) < 0.03 * img_h, f"projected tip off the drawn tip by ({du:.0f}, {dv:.0f}) px"
    boxes = label_boxes(frame, wire, cam, cam_sx * sx, cam_sy * sy)
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            assert not overlap(boxes[i][1], boxes[j][1]), f"labels overlap: {boxes[i]} and {boxes[j]}"
    panel = frame.locator("[data-gauge='0']").first
    if panel.is_visible():
        pb = frame.locator("[data-gauge='0']").first.evaluate(
            "e => { let p = e; for (let k = 0; k < 8 && p.parentElement; k++) p = p.parentElement;"
            " const r = p.getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom]; }")
        pbox = (pb[0] * sx, pb[1] * sy, pb[2] * sx, pb[3] * sy)
        for name, b in boxes:
            assert not overlap(b, pbox), f"label {name} under the legend panel: {b} vs {pbox}"
    out = {"tip_px": (cx, cy), "labels": len(boxes), "size": (img_w, img_h)}
    if ring:
        legend = frame.locator("[data-legend='ring_scale']").first.text_content()
        out["ring"] = check_ring(png, wire, cam, cam_sx * sx, cam_sy * sy, legend, server.state()["headroom"])
    return out


def wait_rendered(page, canvas, wire: ViserWire, timeout_s: float = 300.0) -> None:
    """Until the software-rendered scene shows the tip marker (first frames are slow without a GPU;
    on a heavily loaded machine a screenshot can itself time out: then try again)."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    t_end = time.monotonic() + timeout_s
    png = b""
    while time.monotonic() < t_end:
        try:
            png = shoot(page, canvas)
        except PlaywrightTimeout:
            continue
        if magenta_centroid(png)[2] >= 12:
            return
        time.sleep(3.0)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "view3d_not_rendered.png").write_bytes(png)
    cam = wire.camera and {k: wire.camera[k] for k in ("position", "look_at", "fov", "image_width")}
    raise AssertionError(f"the 3D view never drew the tip (last frame: {ARTIFACTS / 'view3d_not_rendered.png'}; "
                         f"{len(wire.nodes)} scene nodes, camera {cam})")


def dismiss_notices(frame) -> None:
    """Close viser's 'software WebGL' notice (a GPU-less test machine's, not the view's)."""
    for btn in frame.get_by_role("alert").locator("button").all():
        with contextlib.suppress(Exception):
            btn.click(timeout=5000)


def viser_frame(page, server: Server):
    """The console's embedded viser iframe as a Playwright Frame."""
    return next(f for f in page.frames if f":{server.viser_port}" in (f.url or ""))


def open_view_page(ctx, server: Server) -> tuple[object, object, ViserWire]:
    """The viser page in its own tab of ``ctx``, rendered: (page, canvas, wire)."""
    page = ctx.new_page()
    page.set_default_timeout(120_000)   # software GL on a shared machine: first frames take a minute
    wire = ViserWire(server.viser_port)
    wire.attach(page)
    page.goto(f"http://127.0.0.1:{server.viser_port}/")
    canvas = page.locator("canvas").first
    canvas.wait_for()
    wait_rendered(page, canvas, wire)
    dismiss_notices(page)
    return page, canvas, wire


# ---------------------------------------------------------------- tests
@pytest.mark.parametrize(("width", "height"), SIZES)
def test_view_framing_presets_and_labels(browser, server: Server, width: int, height: int) -> None:
    """The viser page itself: initial framing and each camera preset keep the tip in the central
    third, no labels overlap; screenshots of every preset."""
    ctx = browser.new_context(viewport={"width": width, "height": height})
    try:
        page, canvas, wire = open_view_page(ctx, server)
        time.sleep(1.0)
        figures = {}
        for preset, label in PRESET_BUTTONS.items():
            if preset != "follow":
                page.get_by_role("button", name=label, exact=True).click()
                time.sleep(2.5)
            shot = SHOTS / f"view3d_{preset}_{width}x{height}.png" if preset == "follow" or width == 1280 else None
            figures[preset] = check_view(page, page, canvas, wire, server, shot,
                                         ring=preset in ("follow", "side_alpha"))
        assert wire.decode_errors == 0
        print(f"\n{width}x{height}: " + "; ".join(f"{k}: tip {v['tip_px'][0]:.0f},{v['tip_px'][1]:.0f} px, "
                                                 f"{v['labels']} labels on screen" for k, v in figures.items()))
        print("headroom rings (pixels, radius min–max mm): "
              + "; ".join(f"{k}: {v['ring']}" for k, v in figures.items() if "ring" in v))
    finally:
        ctx.close()


@pytest.mark.parametrize(("width", "height"), SIZES)
def test_console_large_3d_tile_keeps_keyboard(browser, server: Server, width: int, height: int) -> None:
    """The console's 'large' layout gives the 3D view most of the middle; the view is framed as
    on its own page; after a click into the view, Space still triggers the console's E-STOP."""
    ctx, con = open_console(browser, server, width, height,
                            storage={"emns.view3d": "on", "emns.layout3d": "large"})
    wire = ViserWire(server.viser_port)
    wire.attach(con.page)
    page = con.page
    page.set_default_timeout(120_000)
    try:
        page.reload()
        page.wait_for_function("window.__emns !== undefined && window.__emns.frames > 5", timeout=20000)
        assert page.locator("#view3d-large").is_checked()
        tile = page.locator("#viser").bounding_box()
        # the largest tile on the page: ≥ 40 % of the width, ≥ 25 % of the whole window
        assert tile["width"] >= 0.4 * width and tile["width"] * tile["height"] >= 0.25 * width * height, \
            f"3D tile {tile} is small"
        frame = page.frame_locator("#viser")
        canvas = frame.locator("canvas").first
        canvas.wait_for()
        wait_rendered(page, canvas, wire)
        dismiss_notices(frame)
        time.sleep(1.5)
        fig = check_view(page, viser_frame(page, server), canvas, wire, server, None)
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SHOTS / f"console_large3d_{width}x{height}.png"))
        # keyboard: orbit in the view, then Space must reach the console
        assert server.state()["state"] != "estop"
        b = canvas.bounding_box()
        page.mouse.move(b["x"] + b["width"] * 0.3, b["y"] + b["height"] * 0.6)
        page.mouse.down()
        page.mouse.move(b["x"] + b["width"] * 0.35, b["y"] + b["height"] * 0.62, steps=4)
        page.mouse.up()
        time.sleep(0.3)
        page.keyboard.press("Space")
        server.wait_state(lambda s: s.get("state") == "estop", timeout_s=5.0, what="E-STOP from Space")
        print(f"\nconsole {width}x{height}: 3D tile {tile['width']:.0f}x{tile['height']:.0f} px, "
              f"tip {fig['tip_px'][0]:.0f},{fig['tip_px'][1]:.0f} px of {fig['size']}, {fig['labels']} labels")
        errors = [e for e in con.errors if "WebGL" not in e]
        assert not errors, errors
    finally:
        ctx.close()
        with contextlib.suppress(Exception):
            tok = server.post("/api/operator/claim", {"name": "view3d-test"})["token"]
            server.post("/api/reset", token=tok)
            server.post("/api/operator/release", token=tok)


def test_view_follows_the_tip_as_it_advances(browser, server: Server) -> None:
    """Driving the advancer from the console moves the tip ≥ 15 mm; the camera the browser reports
    moves with it (≥ 60 % of the travel along it) and the tip stays in the central third."""
    ctx, con = open_console(browser, server, 1280, 800, storage={"emns.view3d": "on", "emns.layout3d": "large"})
    wire = ViserWire(server.viser_port)
    wire.attach(con.page)
    page = con.page
    page.set_default_timeout(120_000)
    token = None
    try:
        page.reload()
        page.wait_for_function("window.__emns !== undefined && window.__emns.frames > 5", timeout=20000)
        frame = page.frame_locator("#viser")
        canvas = frame.locator("canvas").first
        canvas.wait_for()
        wait_rendered(page, canvas, wire)
        token = con.claim()
        if server.state()["state"] in ("fault", "estop"):   # e.g. a loop stall latched while the view loaded
            server.post("/api/reset", token=token)
            server.wait_state(lambda s: s.get("state") not in ("fault", "estop"), what="reset")
        page.locator("input[name=mode][value=manual]").check(force=True)
        server.wait_state(lambda s: s.get("mode") == "manual", what="manual mode")
        p0 = np.asarray(server.state()["tip"]["p"], float)
        look0 = np.asarray(wire.camera["look_at"], float)
        # drive until the tip has advanced 15 mm (5 mm/s at full speed: 3 s on an idle machine; a
        # loaded one delivers fewer of the page's commands, so the travel, not a time, ends it)
        page.keyboard.down("Shift")
        page.keyboard.down("KeyR")
        try:
            server.wait_state(lambda s: np.linalg.norm(np.asarray(s["tip"]["p"], float) - p0) >= 0.0155,
                              timeout_s=60.0, what="the tip advanced 15 mm")
        finally:
            page.keyboard.up("KeyR")
            page.keyboard.up("Shift")
        server.wait_state(lambda s: abs(s["advancer"]["speed_mm_s"]) < 0.05, timeout_s=30.0, what="advancer stopped")
        p1 = np.asarray(server.state()["tip"]["p"], float)
        moved_mm = float(np.linalg.norm(p1 - p0)) * 1e3
        assert moved_mm >= 15.0, f"the tip moved only {moved_mm:.1f} mm"
        # the camera the browser reports moves with the tip (its reports lag the server's moves)
        d_tip = p1 - p0

        def followed() -> float:
            d_look = np.asarray(wire.camera["look_at"], float) - look0
            return float(np.dot(d_look, d_tip)) / float(np.dot(d_tip, d_tip))

        t_end = time.monotonic() + 60.0
        while followed() < 0.6 and time.monotonic() < t_end:
            time.sleep(0.25)
        assert followed() >= 0.6, f"camera look-at followed {followed():.0%} of the tip's {d_tip * 1e3} mm"
        check_view(page, viser_frame(page, server), canvas, wire, server, None)
        print(f"\ntip advanced {moved_mm:.1f} mm; the reported camera look-at followed {followed():.0%} of it")
    finally:
        ctx.close()
        if token:
            with contextlib.suppress(Exception):
                server.post("/api/operator/release", token=token)


def _page_px(canvas, cam: dict, p_w: np.ndarray) -> tuple[float, float]:
    """Page px where the browser's own camera ``cam`` draws a world point."""
    box = canvas.bounding_box()
    u, v, z = project(cam, p_w)
    assert z > 0, "the point is behind the camera"
    return (box["x"] + u * box["width"] / float(cam["image_width"]),
            box["y"] + v * box["height"] / float(cam["image_height"]))


def _click_world(page, canvas, wire: ViserWire, p_w: np.ndarray) -> tuple[float, float]:
    """Click the canvas where the browser's camera projects a world point; the page px."""
    x, y = _page_px(canvas, wire.camera, p_w)
    page.mouse.click(x, y)
    return x, y


def _wait_status(locator, pattern: str, after: int = -1, timeout_s: float = 60.0) -> tuple[re.Match, int]:
    """Until the view's steering status (a message after number ``after``) matches ``pattern``
    (a regex); the match and the message's number."""
    t_end = time.monotonic() + timeout_s
    text = ""
    while time.monotonic() < t_end:
        text = locator.text_content() or ""
        n = int(locator.get_attribute("data-n") or 0)
        m = re.search(pattern, text)
        if m and n > after:
            return m, n
        time.sleep(0.2)
    raise AssertionError(f"{pattern!r} never shown; last: {text!r}")


def _click_for_status(view, canvas, wire: ViserWire, p_w: np.ndarray, status, after: int,
                      pattern: str = "sent|Not sent|Refused|unreachable|range") -> int:
    """Click a world point on the steering sphere until the view answers with a new status (a
    click before the software renderer drew the sphere hits nothing; a repeat is harmless);
    the status's number."""
    for _ in range(6):
        _click_world(view, canvas, wire, p_w)
        try:
            return _wait_status(status, pattern, after, timeout_s=20.0)[1]
        except AssertionError:
            continue
    raise AssertionError(f"no answer to 6 clicks on the sphere; last status {status.text_content()!r}")


def test_click_to_steer_needs_the_seat_and_the_deadman(browser, server: Server) -> None:
    """3D click-to-steer against the real server, the 3D view in its own window beside the
    console (as "open full screen" gives it): the viewer is paired with the seat through the
    console (code shown in the view, allowed in the console); a click on the direction sphere
    without the deadman changes nothing; with the deadman (pad RB) the setpoint becomes the
    clicked direction (its point on the sphere projects onto the clicked pixel); a click far
    beyond the headroom is shown unreachable and not sent; releasing the seat ends the pairing."""
    from control.frames import n_from_angles
    from server.view3d.steer import SPHERE_RADIUS_M

    r_wh = np.asarray(server.get("/api/config")["holder"]["world_from_holder"]["rotation"], float)
    ctx, con = open_console(browser, server, 1280, 800)          # its own 3D tile off (the default here)
    vctx = browser.new_context(viewport={"width": 1280, "height": 800})
    page = con.page
    token = None
    try:
        view, canvas, wire = open_view_page(vctx, server)
        token = con.claim()
        if server.state()["state"] in ("fault", "estop"):      # e.g. a loop stall latched on a loaded machine
            server.post("/api/reset", token=token)
            server.wait_state(lambda s: s["state"] not in ("fault", "estop"), timeout_s=30.0, what="faults reset")
        page.locator("input[name=mode][value=attitude]").check(force=True)
        server.wait_state(lambda s: s.get("mode") == "attitude", timeout_s=30.0, what="attitude mode")
        status = view.locator("[data-steer=status]")
        view.get_by_role("button", name="Steer from this view").click()
        m, n = _wait_status(status, r"Pairing code ([0-9]{4})")
        code = m.group(1)
        page.locator(f"#steer3d button[data-code='{code}']").click(timeout=60_000)
        _, n = _wait_status(status, "Paired", n)
        t_end = time.monotonic() + 60.0
        while not (wire.nodes.get("/steer/sphere", {}).get("visible")) and time.monotonic() < t_end:
            time.sleep(0.2)
        assert wire.nodes.get("/steer/sphere", {}).get("visible"), "the direction sphere was never shown"

        def near_point(s: dict) -> tuple[np.ndarray, np.ndarray]:
            """The tip and the sphere point 3° in α, 1.5° in β from the present direction."""
            tip = np.asarray(s["tip"]["p"], float)
            a, b = math.radians(s["tip"]["alpha_deg"]), math.radians(s["tip"]["beta_deg"])
            return tip, tip + SPHERE_RADIUS_M * n_from_angles(a + math.radians(3.0), b + math.radians(1.5), r_wh)

        # 1) seat and pairing, no deadman: nothing changes
        s0 = server.state()
        ref0 = (s0["ref"]["alpha_deg"], s0["ref"]["beta_deg"])
        n = _click_for_status(view, canvas, wire, near_point(s0)[1], status, n)
        assert "hold the deadman" in status.text_content(), status.text_content()
        s = server.state()
        assert (s["ref"]["alpha_deg"], s["ref"]["beta_deg"]) == ref0

        # 2) the deadman held on the pad: the setpoint is the clicked direction
        page.evaluate("__padConnect(); __pad.buttons[5] = 1")
        for _ in range(6):     # a loaded machine can delay the page's commands past the deadman: again
            server.wait_state(lambda s: s["operator"]["enable"] and s["state"] == "running", timeout_s=30.0,
                              what="deadman held, running")
            tip, near = near_point(server.state())
            cam = dict(wire.camera)
            x, y = _page_px(canvas, cam, near)
            n = _click_for_status(view, canvas, wire, near, status, n)
            if "hold the deadman" not in status.text_content():
                break
        assert "Setpoint" in status.text_content(), status.text_content()
        s2 = server.wait_state(lambda s: (s["ref"]["alpha_deg"], s["ref"]["beta_deg"]) != ref0, timeout_s=30.0,
                               what="the clicked setpoint")
        n_ref = n_from_angles(math.radians(s2["ref"]["alpha_deg"]), math.radians(s2["ref"]["beta_deg"]), r_wh)
        px = _page_px(canvas, cam, tip + SPHERE_RADIUS_M * n_ref)
        miss_px = math.hypot(px[0] - x, px[1] - y)
        assert miss_px < 4.0, f"the setpoint's sphere point at {px}, clicked at ({x:.0f}, {y:.0f})"
        time.sleep(1.0)
        SHOTS.mkdir(parents=True, exist_ok=True)
        (SHOTS / "view3d_steer_1280x800.png").write_bytes(shoot(view, canvas))

        # 3) far beyond the headroom: shown unreachable, not sent
        ref2 = (s2["ref"]["alpha_deg"], s2["ref"]["beta_deg"])
        a1, b1 = math.radians(s2["tip"]["alpha_deg"]), math.radians(s2["tip"]["beta_deg"])
        far = tip + SPHERE_RADIUS_M * n_from_angles(a1 + math.radians(50.0), b1, r_wh)
        n = _click_for_status(view, canvas, wire, far, status, n)
        assert "unreachable" in status.text_content(), status.text_content()
        assert wire.nodes.get("/steer/unreachable", {}).get("visible")
        s3 = server.state()
        assert (s3["ref"]["alpha_deg"], s3["ref"]["beta_deg"]) == ref2

        # 4) the seat released: the pairing ends (the setpoint and mode put back for the next tests)
        page.evaluate("__pad.buttons[5] = 0")
        for path, body in (("/api/setpoint", {"alpha_deg": ref0[0], "beta_deg": ref0[1]}),
                           ("/api/mode", {"mode": "idle"})):
            server.http.put(path, json=body, headers=server.headers(token)).raise_for_status()
        errors = [e for e in con.errors if "WebGL" not in e]    # before the release (a poll in flight then
        assert not errors, errors                                # may meet the dead token: a 403)
        page.locator("#btn-release").click()
        server.wait_state(lambda s: s.get("owner") is None, timeout_s=30.0, what="seat released")
        token = None
        _wait_status(status, "pairing ended", n)
        print(f"\nclick-to-steer: code {code}; setpoint ({ref0[0]:.2f}, {ref0[1]:.2f}) -> "
              f"({ref2[0]:.2f}, {ref2[1]:.2f}) deg; its sphere point {miss_px:.1f} px from the click")
    finally:
        vctx.close()
        ctx.close()
        if token:
            with contextlib.suppress(Exception):
                server.post("/api/operator/release", token=token)
