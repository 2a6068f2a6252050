"""The console's disturbance readout (web/js/disturbance.js) for the telemetry's controller
section: the cardiac and the respiratory period each when locked, with its engagement, and the
text the live console test waits for when neither is (tests/web/test_console.py)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

JS = Path(__file__).resolve().parents[2] / "web" / "js" / "disturbance.js"


def _texts(sections: list[dict | None]) -> list[str]:
    node = shutil.which("node")
    assert node is not None, "Node.js is needed (make test installs it)"
    src = JS.read_text()
    script = (f"const m = await import('data:text/javascript,' + encodeURIComponent({json.dumps(src)}));"
              f"console.log(JSON.stringify({json.dumps(sections)}.map((c) => m.disturbanceText(c))));")
    p = subprocess.run([node, "--input-type=module", "-e", script], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout)


def test_disturbance_readout() -> None:
    none = {"disturbance_period_s": None, "compensation_engaged": False, "respiratory_period_s": None,
            "respiratory_engaged": False}
    cardiac = none | {"disturbance_period_s": 0.8333, "compensation_engaged": True}
    both = cardiac | {"respiratory_period_s": 4.0, "respiratory_engaged": False}
    assert _texts([none, None, cardiac, both]) == [
        "disturbance period: not locked",
        "disturbance period: not locked",
        "disturbance period: cardiac 0.833 s (72 /min), engaged",
        "disturbance period: cardiac 0.833 s (72 /min), engaged; respiratory 4.00 s (15.0 /min), off",
    ]
