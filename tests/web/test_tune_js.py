"""The tune panel's "gains in effect" (web/js/tune.js, run under Node with a stub page): two
``GET /api/tune/gains`` in flight at once (the 2 s poll and the one after Apply) that answer out
of order leave the newer answer shown, not the older one (which said the gains before Apply)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

JS = Path(__file__).resolve().parents[2] / "web" / "js" / "tune.js"

SCRIPT = """
const els = {};
globalThis.document = { getElementById: (id) => (els[id] ??= { dataset: {}, textContent: "" }) };
const m = await import('data:text/javascript,' + encodeURIComponent(SRC));
const pending = [];
const api = { get: () => new Promise((resolve) => pending.push(resolve)) };
const tune = new m.Tune(api, { say: () => {}, fail: () => () => {}, isOperator: () => true });
const gains = (source, previous) => ({ in_effect: { source, kp_nm_per_rad: 1e-5, kd_nms_per_rad: 1e-7,
  ki_nm_per_rad_s: 0, repetitive_gain: 0.5, repetitive_lead_ms: 65, repetitive_window: 17,
  estimator_model: "constant_velocity" }, previous });
const shown = [];
const poll = tune.refreshGains();          // the periodic poll, sent before Apply
const after = tune.refreshGains();         // Apply's, sent after it
pending[1](gains("p1", { source: "config" }));   // the newer answers first ...
await after;
shown.push([els["tune-gains"].dataset.source, els["btn-tune-revert"].disabled]);
pending[0](gains("config", null));               // ... then the older one
await poll;
shown.push([els["tune-gains"].dataset.source, els["btn-tune-revert"].disabled]);
console.log(JSON.stringify(shown));
"""


def test_an_older_gains_answer_does_not_replace_a_newer_one() -> None:
    node = shutil.which("node")
    assert node is not None, "Node.js is needed (make test installs it)"
    script = f"const SRC = {json.dumps(JS.read_text())};\n{SCRIPT}"
    p = subprocess.run([node, "--input-type=module", "-e", script], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr[-2000:]
    # the proposal's gains (with a previous set: Revert enabled) stay shown after the late answer
    assert json.loads(p.stdout) == [["p1", False], ["p1", False]]
