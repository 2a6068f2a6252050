"""Console benchmark: plot redraws per second in Debian's Chromium (headless, software GL) over
``duration_s`` of 60 Hz telemetry from a real ``emns serve``, and the CPU Chromium and the server
spend on it.  Target: ≥ 30 redraws/s (the console's plots stay smooth).  The console is opened
read-only (no claim): the plots draw what telemetry brings whether or not anyone drives.

``tests/web/test_console_perf.py`` checks what is not timing in the same setting (JS heap growth,
the seat kept, no page errors); this suite owns the frame-rate target, printed beside the figure.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

CHROMIUM = "/usr/bin/chromium"
TARGET_REDRAWS_PER_S = 30.0


def run(quick: bool = False, config_overlays: list | None = None, duration_s: float | None = None) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    from tests.harness import Server

    dur = duration_s if duration_s is not None else (10.0 if quick else 60.0)
    with tempfile.TemporaryDirectory() as tmp:
        server = Server(Path(tmp), config_files=[Path(p) for p in config_overlays or []])
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                            args=["--no-sandbox", "--use-gl=swiftshader"])
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.add_init_script('localStorage.setItem("emns.view3d", "off")')
                page.goto(server.url)
                page.wait_for_function("window.__emns !== undefined && window.__emns.frames > 5", timeout=60000)
                time.sleep(min(5.0, dur / 4))                          # JIT and plot arrays settle
                r0, f0, t0 = page.evaluate("[__emns.renders, __emns.frames, performance.now()]")
                time.sleep(dur)
                r1, f1, t1 = page.evaluate("[__emns.renders, __emns.frames, performance.now()]")
                browser.close()
        finally:
            server.stop()
    dt = (t1 - t0) / 1e3
    fps, tel = (r1 - r0) / dt, (f1 - f0) / dt
    verdict = "PASS" if fps >= TARGET_REDRAWS_PER_S else "FAIL"
    print(f"[console] {dt:.0f} s: {tel:.1f} telemetry frames/s received, {fps:.1f} plot redraws/s "
          f"(target >= {TARGET_REDRAWS_PER_S:.0f}: {verdict}); load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} CPUs", flush=True)
    return {"duration_s": round(dt, 1), "telemetry_frames_per_s": round(tel, 1), "plot_redraws_per_s": round(fps, 1),
            "target_redraws_per_s": TARGET_REDRAWS_PER_S, "verdict": verdict,
            "load_average": round(os.getloadavg()[0], 1)}
