"""API fuzzing (schemathesis) of every operation of a running ``emns serve``'s ``/openapi.json``.

Two callers: **anonymous** (no operator token, no API key — the fuzzer's own random
``Authorization``/``X-API-Key`` values) while the test's operator holds the claim, and the
**operator** (its bearer token and the API key).  For every generated request (positive and
negative generation modes): no 5xx, the response conforms to the schema (documented status
code, content type, body schema), and a rejected request (4xx) changes nothing — owner, mode,
reference, latched state, faults, claim holder and trial list are compared before/after.  The
only calls the anonymous caller may get through are the reads and ``POST /api/estop`` (stopping
is allowed to anyone, docs/architecture.md §6): after an accepted e-stop the test asserts the safe state
(``estop``, zero commanded currents) and resets with its token.  Accepted batch trials are
cancelled at once, a successful release is followed by a new claim.

Bounded in ``make test`` (``FUZZ_EXAMPLES`` per operation, mode and caller; default 4); ``make
fuzz`` sets a larger number.
"""

from __future__ import annotations

import os
import secrets
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Flaky, Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from tests.harness import Server, record_figure

FUZZ_EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "4"))
# ~84 x FUZZ_EXAMPLES requests, each between state snapshots: 336 took 94 s at load 4 on 2 cores and
# more than the suite's 600 s per test at load 15-18; 6 s a request (what is checked is every
# answer, not its time)
FUZZ_TIMEOUT_S = max(600, 6 * 84 * FUZZ_EXAMPLES)
KEY_ENV = "EMNS_FUZZ_API_KEY"
# What an anonymous caller may be granted (reads, and stopping).
ANON_ALLOWED = {("POST", "/api/estop")}
# Faults a loaded machine raises by itself (timing, and the amplifier watchdog a stall trips): not
# something a request can cause, so not compared.  An e-stop or any other fault is.
TIMING_FAULTS = {"overruns", "loop_stall", "amplifier", "current_tracking"}


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    key = secrets.token_urlsafe(24)
    overlay = {"server": {"api_key_env": KEY_ENV, "claim_timeout_s": 3600.0},
               "safety": {"stall_fault_periods": 200.0}, "twin": {"amplifier": {"watchdog_ms": 2000.0}}}
    s = Server(Path(tmp_path_factory.mktemp("fuzz")), overlay=overlay, fault_injection=False,
               env={KEY_ENV: key}, api_key=key, log_level="warning")
    try:
        yield s
    finally:
        s.stop()
        s.reap_group()


class Operator:
    """The test's operator: holds the claim; re-claims after a release, resets after an e-stop."""

    def __init__(self, server: Server) -> None:
        self.s = server
        self.token = server.claim("fuzz-operator")

    def headers(self) -> dict[str, str]:
        return self.s.headers(self.token)

    def ensure_claim(self) -> None:
        h = self.s.health()["operator"]
        if not h["claimed"]:
            self.token = self.s.claim("fuzz-operator")

    def reset(self) -> None:
        self.ensure_claim()
        r = self.s.http.post("/api/reset", headers=self.headers())
        assert r.status_code == 200, r.text
        self.s.wait_state(lambda f: f["state"] not in ("estop", "fault"))


def snapshot(s: Server, settle_periods: int = 3) -> dict[str, Any]:
    """What a rejected request must not change; waits until the loop has run ``settle_periods``
    periods past the call so that anything the call queued would show."""
    seq0 = s.state()["seq"]
    f = s.wait_state(lambda f: f["seq"] >= seq0 + settle_periods, timeout_s=5.0)
    op = s.health()["operator"]
    trials = s.http.get("/api/trials").json()
    return {
        "owner": f["owner"], "mode": f["mode"], "ref": f["ref"],
        "estop": f["state"] == "estop",
        "faults": sorted(x["code"] for x in f["faults"] if x["code"] not in TIMING_FAULTS | {"estop"}),
        "claimed": op["claimed"], "claim_name": op["name"],
        "trials": sorted(t["id"] for t in trials),
    }


def fuzz_operation(s: Server, schema: Any, op: Any, mode: GenerationMode, caller: str, oper: Operator,
                   stats: Counter) -> None:
    method, path = op.method.upper(), op.path
    checks = [status_code_conformance, content_type_conformance, response_schema_conformance]

    @given(case=op.as_strategy(generation_mode=mode))
    @settings(max_examples=FUZZ_EXAMPLES, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck), derandomize=True)
    def one(case: Any) -> None:
        try:
            check_one(case)
        except Exception as exc:   # kept: hypothesis's replay of this case may not reproduce it
            failures.append(f"{type(exc).__name__}: {exc}")
            raise

    def check_one(case: Any) -> None:
        oper.ensure_claim()
        before = snapshot(s, settle_periods=1)
        headers = oper.headers() if caller == "operator" else None
        # answered at all is what is under test, not how fast: a plant design is seconds of CPU, and
        # on a loaded 2-core machine it took more than 20 s (a CI failure)
        resp = case.call(base_url=s.url, headers=headers, timeout=120)
        code = resp.status_code
        stats[f"{code}"] += 1
        assert code < 500, f"{method} {path} ({caller}, {mode}) → {code}: {resp.text[:300]}\n{case.as_curl_command()}"
        case.validate_response(resp, checks=checks)
        assert s.alive(), "server died"
        if code >= 400:
            after = snapshot(s)
            assert after == before, (f"rejected {method} {path} ({caller}, {code}) changed the state:\n"
                                     f"before {before}\nafter  {after}\n{case.as_curl_command()}")
            return
        # accepted: who may, and bring the system back to the baseline
        if caller == "anonymous" and method != "GET":
            assert (method, path) in ANON_ALLOWED, f"anonymous {method} {path} was accepted ({code})"
        if path == "/api/estop":
            f = s.wait_state(lambda f: f["state"] == "estop", timeout_s=3.0)
            assert all(x == 0 for x in f["currents"]["cmd"]), f["currents"]
            stats["estop_safe"] += 1
            oper.reset()
        elif path == "/api/trials" and method == "POST":
            tid = resp.json()["id"]
            s.http.post(f"/api/trials/{tid}/cancel", headers=s.headers())
            stats["trials_accepted"] += 1
        elif path == "/api/tune/identify" and method == "POST":
            jid = resp.json()["id"]
            s.http.post(f"/api/tune/identify/{jid}/cancel", headers=oper.headers())
            s.wait_state(lambda f: f["owner"] == "operator", timeout_s=20.0)
            stats["identify_accepted"] += 1
        elif path == "/api/operator/release":
            oper.ensure_claim()
        elif path == "/api/pose_source" and method == "POST" and resp.json()["changed"]:
            # an accepted switch restarted the loop (docs/architecture.md §7.7): switch back, the
            # same way, so the rest runs on the harness's pose source
            stats["pose_source_switches"] += 1
            back = s.http.post(path, json={"pose_source": "twin_pose"}, headers=oper.headers())
            assert back.status_code == 200 and back.json()["changed"], back.text
        if s.state()["state"] in ("estop", "fault"):
            oper.reset()

    failures: list[str] = []
    try:
        one()
    except Unsatisfiable:
        stats[f"unsatisfiable {method} {path} {mode}"] += 1
    except Flaky as exc:
        # the failing case did not fail again on replay (e.g. "Unreliable assumption"): report the
        # failure the first run saw, not hypothesis's note about the replay
        raise AssertionError(f"{method} {path} ({caller}, {mode}) failed once, not on replay: "
                             f"{failures[:1] or exc}") from exc


@pytest.mark.slow
@pytest.mark.timeout(FUZZ_TIMEOUT_S)
def test_fuzz_every_operation(fuzz_server: Server) -> None:
    s = fuzz_server
    schema = schemathesis.openapi.from_url(f"{s.url}/openapi.json")
    ops = [r.ok() for r in schema.get_all_operations()]
    assert len(ops) >= 18, [f"{o.method} {o.path}" for o in ops]
    oper = Operator(s)
    stats: Counter = Counter()
    h0 = s.proc_figures()
    t0 = time.monotonic()
    n_ops = 0
    try:
        for caller in ("anonymous", "operator"):
            for op in ops:
                for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
                    fuzz_operation(s, schema, op, mode, caller, oper, stats)
                n_ops += 1
    finally:
        elapsed = time.monotonic() - t0
    h = s.health()
    # the loop started once, and twice more per accepted pose-source switch (there and back)
    assert s.alive() and h["loop"]["alive"] and h["loop"]["starts"] == 1 + 2 * stats["pose_source_switches"], h
    unsat = [k for k in stats if k.startswith("unsatisfiable")]
    # an operation the fuzzer cannot generate for at all would be an untested operation
    assert not [k for k in unsat if "POSITIVE" in k.upper()], unsat
    h1 = s.proc_figures()
    record_figure("fuzz_api", operations=len(ops), examples_per_op_mode_caller=FUZZ_EXAMPLES,
                  requests=sum(v for k, v in stats.items() if k.isdigit()),
                  status_counts={k: v for k, v in sorted(stats.items()) if k.isdigit()},
                  estop_accepted_and_safe=stats["estop_safe"], trials_accepted_and_cancelled=stats["trials_accepted"],
                  pose_source_switches=stats["pose_source_switches"],
                  unsatisfiable=unsat, elapsed_s=round(elapsed, 1), loop_stats=h["loop"]["stats"],
                  server_rss_kb=(h0["server_rss_kb"], h1["server_rss_kb"]))
