"""The refusal rules of a run's proposal (``server.tune_jobs``) on made-up responses: a static gain
that is not positive and a response buried in noise are refused, a clean one is not."""

from __future__ import annotations

import asyncio

import numpy as np

from server.tune_jobs import MIN_SNR, response_problems

F = np.arange(1.0, 26.0)
G = 4e4 / (1 + 1j * F / 12.0)


def _frf(g: np.ndarray, sigma: np.ndarray) -> dict[str, list[float]]:
    return {"g_re": g.real.tolist(), "g_im": g.imag.tolist(), "sigma_nl": sigma.tolist()}


def test_a_clean_response_passes() -> None:
    assert response_problems({"K_rad_per_nm": 4e4}, _frf(G, np.abs(G) / (2 * MIN_SNR))) == []


def test_a_negative_gain_and_a_noisy_response_are_refused() -> None:
    (p,) = response_problems({"K_rad_per_nm": -5e4}, _frf(G, np.abs(G) / (2 * MIN_SNR)))
    assert "is not positive" in p
    (p,) = response_problems({"K_rad_per_nm": 4e4}, _frf(G, np.abs(G) / (0.5 * MIN_SNR)))
    assert "mostly noise" in p and "5" in p


class _LoopStandIn:
    """What ``TuneJobs`` sees of the loop process and the server (a stand-in, no process): frames
    published every 10 ms from the loop's owner and trial, operations answered between two
    frames as the loop process does (the op applies after the frame it was read at; a command
    after a loaded machine's round trip), and a hub whose newest frame can be held back (a
    starved server process reads the ring late)."""

    def __init__(self) -> None:
        from control.config import load_config
        from server.auth import ClaimManager

        self.cfg = load_config()
        self.claims = ClaimManager(60.0)
        self.claims.claim("tuner")
        self.trials = type("Trials", (), {"realtime_id": None})()
        self.loop = type("Loop", (), {"alive": True})()
        self.hub = self
        self.owner, self.trial, self.seq = "operator", None, 0
        self.frames: dict[int, dict] = {}
        self.held: int | None = None         # the hub's newest frame while held back
        self.ident_state = "running"
        self._publish()

    def _publish(self) -> None:
        self.seq += 1
        self.frames[self.seq] = {"seq": self.seq, "owner": self.owner, "trial": self.trial, "mode": "idle"}

    async def publish_forever(self) -> None:
        while True:
            await asyncio.sleep(0.01)
            self._publish()

    def latest_frame(self) -> dict:
        return self.frames[self.held if self.held is not None else self.seq]

    def newest_loop_seq(self) -> int:
        return self.seq

    async def call(self, op: str, payload: object = None) -> dict:
        self._publish()                       # the frame the loop publishes before it reads the op
        if op == "start_identify":
            self.owner, self.trial = "trial", {"name": "identify", "status": "running", "progress": 0.0}
            return {"ok": True, "hold_deg": 0.0}
        if op == "cancel_trial":
            self.ident_state, self.owner, self.trial = "cancelled", None, None
            return {"ok": True}
        if op == "identify_result":
            return {"ok": True, "state": self.ident_state}
        if op == "submit" and payload["command"] == {"type": "claim", "owner": "operator"}:
            await asyncio.sleep(0.2)          # the round trip to a loop process on a loaded machine
            self.owner = "operator"
            return {"ok": True, "seq": None}
        raise AssertionError(f"unexpected loop operation {op} {payload}")

    async def submit(self, command: dict, source: str) -> dict:
        return await self.call("submit", {"command": command, "source": source})

    def event(self, *args: object, **kw: object) -> None:
        pass


def test_identify_follows_only_frames_after_its_start_and_cancel_answers_once_given_back() -> None:
    """(1) The hub still shows the frame the loop published with the start's answer (no trial
    field, after the newest frame before the call): the run is not taken as over (it was: the
    job failed, 'the run ended running').  (2) The cancel answers once the server's newest frame
    shows the loop back with the operator (it answered before the give-back was even sent)."""
    from server.tune_jobs import TuneJobs

    async def scenario() -> tuple[dict, dict, dict]:
        st = _LoopStandIn()
        publisher = asyncio.get_running_loop().create_task(st.publish_forever())
        try:
            jobs = TuneJobs(st)
            st.held = st.seq + 1              # the frame published with the start's answer
            job = await jobs.start({"axis": "alpha", "period_s": 1.0, "realisations": 2, "periods": 2,
                                    "transient_periods": 0})
            await asyncio.sleep(0.6)          # three of _follow's looks at the hub
            during = dict(job)
            st.held = None
            await asyncio.sleep(0.1)
            answer = await jobs.cancel(job["id"])
            return during, dict(answer), st.latest_frame()
        finally:
            publisher.cancel()

    during, answer, frame = asyncio.run(scenario())
    assert during["state"] == "running", during
    assert answer["state"] == "cancelled", answer
    assert frame["owner"] == "operator" and frame["trial"] is None, frame
