"""Console endurance in Chromium against a real ``emns serve`` (the single long browser test):
two minutes of 60 Hz telemetry while driving with the virtual gamepad.  Asserts what is not
timing: the plots keep redrawing in every 10 s window, the JS heap after forced GC grows ≤ 10 %
over the second half, the seat stays claimed, no page errors.  The redraw-rate target (≥ 30/s) is a benchmark figure
(``emns bench --only console``); this test prints the rate it saw beside the load."""

from __future__ import annotations

import os
import statistics
import time
from pathlib import Path

import pytest

from tests.web.conftest import Server, _cleanup, open_console
from tests.web.test_console import enter_manual

pytestmark = pytest.mark.browser

CLK_TCK = os.sysconf("SC_CLK_TCK")


def _procs() -> list[tuple[int, int, str, float]]:
    """(pid, ppid, command line, user + system CPU seconds) of every process (Linux /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            f = (d / "stat").read_text().rsplit(")", 1)[1].split()
            out.append((int(d.name), int(f[1]), cmd, (int(f[11]) + int(f[12])) / CLK_TCK))
        except (OSError, IndexError, ValueError):
            continue
    return out


def cpu_seconds(server_pid: int) -> tuple[float, float]:
    """CPU seconds of (Chromium's processes, the emns serve process and its loop process)."""
    procs = _procs()
    chromium = sum(c for _, _, cmd, c in procs if "chromium" in cmd)
    serve = sum(c for pid, ppid, _, c in procs if pid == server_pid or ppid == server_pid)
    return chromium, serve


@pytest.mark.slow
def test_render_rate_and_heap_over_two_minutes(browser, server: Server) -> None:
    """2 minutes of 60 Hz telemetry while driving: the plots keep drawing and the JS heap after
    forced GC grows ≤ 10 % over the second half (no leak; the first may still settle); the redraw
    rate is printed, its target is the benchmark's."""
    ctx, con = open_console(browser, server)
    token = None
    try:
        page = con.page
        cdp = ctx.new_cdp_session(page)
        enter_manual(con)
        token = con.token()
        page.evaluate("__opLogOn = false; __opLog.length = 0; __padConnect()")
        page.evaluate("""(() => {
            const t0 = performance.now();
            window.__sweep = setInterval(() => {
                const t = (performance.now() - t0) / 1000;
                __pad.axes = [0.5 * Math.cos(2 * Math.PI * 0.3 * t), 0.5 * Math.sin(2 * Math.PI * 0.2 * t), 0, 0];
            }, 10);
            __pad.buttons[5] = 1;
        })()""")
        time.sleep(25.0)   # warm-up past the 20 s plot window (the drawn arrays reach full length), JIT settles

        def heap() -> tuple[float, list[float]]:
            """Retained JS heap: the median of three post-GC readings 1 s apart.  A single reading
            carries ±0.5 MB of whatever is in flight (a tenth of this page's heap), and one of three
            can be an outlier either way: the lowest once read 4.03 MB beside 4.90 and 4.91, which
            made a flat heap (4.91 → 4.94 MB) look like +22 %."""
            got = []
            for i in range(3):
                if i:
                    time.sleep(1.0)
                cdp.send("HeapProfiler.collectGarbage")
                cdp.send("HeapProfiler.collectGarbage")
                got.append(float(cdp.send("Runtime.getHeapUsage")["usedSize"]))
            return statistics.median(got), got

        h0, h0s = heap()
        c0 = (*cpu_seconds(server.proc.pid), time.monotonic())
        r0, f0, t0 = page.evaluate("[__emns.renders, __emns.frames, performance.now()]")
        rates = []
        t_mid, t_end = time.monotonic() + 50.0, time.monotonic() + 105.0
        hm = None
        while time.monotonic() < t_end:
            time.sleep(10.0)
            rates.append(page.evaluate("__emns.drawRate"))
            if hm is None and time.monotonic() >= t_mid:
                hm, hms = heap()
        r1, f1, t1 = page.evaluate("[__emns.renders, __emns.frames, performance.now()]")
        c1 = (*cpu_seconds(server.proc.pid), time.monotonic())
        h1, h1s = heap()
        dt = (t1 - t0) / 1e3
        fps = (r1 - r0) / dt
        tel_hz = (f1 - f0) / dt
        growth = (h1 - h0) / h0
        # a leak grows the heap steadily, so its second half grows too (a 20 % leak over the run
        # is ~9.5 % over the second half); a start still settling (a loaded machine's warm-up
        # read 4.13-4.51 MB beside a flat 5.1) grows the first half only
        growth_late = (h1 - hm) / hm
        mb = lambda xs: [round(x / 1e6, 2) for x in xs]  # noqa: E731
        cpu = [(c1[k] - c0[k]) / (c1[2] - c0[2]) * 100 for k in (0, 1)]
        print(f"\n[web] over {dt:.0f} s: telemetry {tel_hz:.1f} frames/s received, {fps:.1f} plot redraws/s "
              f"(per-10 s samples {rates}); JS heap after GC {h0 / 1e6:.2f} MB → {h1 / 1e6:.2f} MB "
              f"({growth * 100:+.1f} %, second half {growth_late * 100:+.1f} %; readings {mb(h0s)} → {mb(hms)} → "
              f"{mb(h1s)}); CPU: Chromium {cpu[0]:.0f} %, "
              f"emns serve + loop {cpu[1]:.0f} % of one core; load average {os.getloadavg()[0]:.1f} "
              f"on {os.cpu_count()} cores")
        assert fps > 0.0 and min(rates) > 0, rates        # the plots never stopped drawing
        assert growth_late <= 0.10, f"the JS heap still grows: {growth_late * 100:+.1f} % over the second half"
        assert server.state()["owner"] == "operator"   # the seat stayed claimed throughout
        page.evaluate("clearInterval(window.__sweep); __pad.buttons[5] = 0")
        assert not con.errors, con.errors
    finally:
        ctx.close()
        _cleanup(server, token)
