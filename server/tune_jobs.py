"""Identify & tune on the live loop (docs/architecture.md §7.3): identification runs, the gain
proposals made from their fits, and applying one only after the operator confirmed it.

- ``start`` begins a multisine identification at the present pose in the loop
  (``control.sysid.live``, loop op ``start_identify``); a task follows its progress in the
  telemetry frames, fetches the samples when the loop reports the end, fits them in a worker
  thread (never in the loop) and designs a proposal from the fit with the gain rule
  (``control.controllers.design``).  When the run ends the loop is idle; an operator who holds the
  seat gets the currents back; the seat's claim does not lapse while the run lasts.
- A proposal is ``acceptable`` only when the fit is good (``response_problems``: K > 0, median
  |Ĝ_BLA|/σ̂_nl ≥ 10; ``control.sysid.results.fit_problems``: relative SE of K and f0 ≤ 10 %, of
  D ≤ 30 %, SE of T_d ≤ 5 ms, median σ_nl/σ_n ≤ 10) and the
  designed gains meet the margin targets at the pose rate of the run.
- ``apply`` sends the proposal's gains to the loop (op ``gains``: a command only the server may
  send, applied between two periods) and waits until the loop reports them in effect.  Unknown
  id → 404; a proposal superseded by a newer identification, or already applied → 409; a poor
  fit or margins below target → 422.  Nothing else ever sends gains.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from fastapi import HTTPException

from control.controllers.design import ESTIMATOR_MODELS, AttitudeDesign, Loop, Plant, design_controller, lifted
from control.controllers.resolve import loop_of, plant_name
from control.sysid.multisine import SysidConfig
from control.sysid.results import fit_problems

if TYPE_CHECKING:
    from control.config import Config
    from server.state import ServerState

log = logging.getLogger("emns.tune")

# Default excitation: RMS torque that moves the configured plant by about this much (rad).
DEFAULT_RESPONSE_RAD = math.radians(0.5)
TERMINAL = ("done", "failed", "cancelled")


MIN_SNR = 10.0


def response_problems(params: dict[str, Any], frf: dict[str, list[float]]) -> list[str]:
    """Why a run's response cannot be designed from, besides the fit's standard errors: a static
    gain that is not positive (the angle does not follow the torque) or a median over the lines of
    |Ĝ_BLA| / σ̂_nl below ``MIN_SNR`` (a coherence-like ratio: the response is mostly noise or
    distortion; raise the amplitude or the number of realisations)."""
    out = []
    if not params.get("K_rad_per_nm", 0.0) > 0.0:
        out.append(f"poor fit: K = {params.get('K_rad_per_nm')} rad/(N m) is not positive (the angle does not "
                   "follow the torque)")
    g = np.hypot(np.asarray(frf["g_re"]), np.asarray(frf["g_im"]))
    snr = float(np.median(g / np.maximum(np.asarray(frf["sigma_nl"]), 1e-300)))
    if snr < MIN_SNR:
        out.append(f"poor fit: median |G|/sigma_nl = {snr:.3g} over the lines (at least {MIN_SNR:g}): the response "
                   "is mostly noise; raise the amplitude or the number of realisations")
    return out


def design_problems(params: dict[str, Any], a: AttitudeDesign, pose_rate_hz: float) -> list[str]:
    """Why a design must not be used: a poor fit (``fit_problems``) or margins below target."""
    problems = fit_problems(params)
    if not a.targets_met:
        problems.append(f"margins below target: no gain gives PM >= {a.pm_target_deg:g} deg and GM >= "
                        f"{a.gm_target_db:g} dB at {pose_rate_hz:g} Hz pose (best: GM {a.gain_margin_db:.1f} dB, "
                        f"PM {a.phase_margin_deg:.0f} deg); the best compromise is shown")
    return problems


# A request's design is refused beyond this many lifted-loop states: the design's CPU grows with
# their cube (x the ticks per hyperperiod), so a plant that needs more would hold the server for
# minutes (a 0.25 s delay at a 7.5 Hz pose: 80 states, ~100 s of CPU).  The paper's plants, the
# 15 Hz stereo and both fluoroscopy rates need at most 29 (docs/architecture.md §7.3).
MAX_REQUEST_STATES = 40


def check_design_size(plant: Plant, loop: Loop) -> None:
    """ValueError naming the sizes when the plant's lifted loop is beyond what a request may cost."""
    n = max(lifted(plant, loop, m).n for m in ESTIMATOR_MODELS)
    if n > MAX_REQUEST_STATES:
        raise ValueError(f"the lifted loop needs {n} states (at most {MAX_REQUEST_STATES} per request): delay "
                         f"{plant.delay_s:g} s at a {loop.pose_rate_hz:g} Hz pose is outside what is designed here")


def design_proposal(cfg: Config, params: dict[str, Any], pose_latency_s: float, pose_rate_hz: float | None
                    ) -> dict[str, Any]:
    """The rule's gains for an identified plant (``params``: K, f0, D, T_d with ``*_se``), their
    predicted margins and whether to use them (``acceptable``, else the reasons in ``problems``).
    ValueError (or an arithmetic error) when nothing can be designed for the plant."""
    plant = Plant(float(params["K_rad_per_nm"]), float(params["f0_hz"]), float(params["damping"]),
                  float(params["delay_s"]), float(pose_latency_s))
    loop = loop_of(cfg, pose_rate_hz)
    check_design_size(plant, loop)
    dc = cfg.controllers.design
    ic = cfg.controllers.integral
    d = design_controller(plant, loop, dc.phase_margin_deg, dc.gain_margin_db,
                          ic.time_constant_s if ic.enabled else None)
    a, r, i = d.attitude, d.repetitive, d.integral
    problems = design_problems(params, a, loop.pose_rate_hz)
    pm = None if a.phase_margin_deg == float("inf") else a.phase_margin_deg
    gm = None if a.gain_margin_db == float("inf") else a.gain_margin_db
    return {
        "acceptable": not problems, "problems": problems, "pose_rate_hz": loop.pose_rate_hz,
        "kp_nm_per_rad": a.kp_nm_per_rad, "kd_nms_per_rad": a.kd_nms_per_rad, "estimator_model": a.estimator_model,
        "loop_gain": a.loop_gain, "gain_margin_db": gm, "phase_margin_deg": pm, "crossover_hz": a.crossover_hz,
        "closed_loop_bandwidth_hz": a.closed_loop_bandwidth_hz,
        "repetitive": {"gain": r.gain, "lead_ms": r.lead_ms, "window": r.window, "rho_max": r.rho_max},
        # integral action (None: off); the margins above are those of the loop with it
        "integral": None if i is None else {
            "ki_nm_per_rad_s": i.ki_nm_per_rad_s, "integral_time_s": i.integral_time_s,
            "time_constant_s": i.time_constant_s, "target_time_constant_s": i.target_time_constant_s,
            "time_constant_met": i.targets_met, "kp_p_only_nm_per_rad": d.p_only.kp_nm_per_rad},
        "overlay": d.config_overlay(),
    }


def sysid_config(cfg: Config, body: dict[str, Any]) -> SysidConfig:
    """The experiment of an identify request (ValueError when it is not a valid one)."""
    amp = body.get("amplitude_nm")
    if amp is None:
        amp = DEFAULT_RESPONSE_RAD / cfg.controllers.plants[plant_name(cfg)].K_rad_per_nm
    keys = ("axis", "period_s", "f_max_hz", "realisations", "periods", "transient_periods", "seed")
    return SysidConfig(dt_s=1.0 / cfg.loop.rate_hz, amplitude_nm=float(amp), line_spacing=1,
                       **{k: body[k] for k in keys if body.get(k) is not None})


class TuneJobs:
    """The identification runs and proposals of one server (in memory; the newest run is the one
    whose proposal may be applied)."""

    def __init__(self, st: ServerState) -> None:
        self.st = st
        self.jobs: dict[str, dict[str, Any]] = {}
        self.proposals: dict[str, dict[str, Any]] = {}
        self._ids = itertools.count(1)
        self.running: str | None = None
        self.newest_proposal: str | None = None
        self._tasks: set[asyncio.Task] = set()
        self._followers: dict[str, asyncio.Task] = {}     # running identifications' _follow tasks

    def _new_id(self, prefix: str) -> str:
        return f"{prefix}{next(self._ids):04d}-{int(time.time()) % 100000:05d}"

    # -- identification ---------------------------------------------------------------------------
    async def start(self, body: dict[str, Any]) -> dict[str, Any]:
        st = self.st
        try:
            s = sysid_config(st.cfg, body)
        except ValueError as exc:
            raise HTTPException(422, f"invalid identification: {exc}") from None
        duration = s.realisations * s.periods * s.period_s
        if duration > 600.0:
            raise HTTPException(422, f"the run would take {duration:g} s (at most 600 s): fewer realisations, "
                                     "periods or a shorter period")
        if self.running is not None:
            raise HTTPException(409, f"identification {self.running} is still running")
        if st.trials.realtime_id is not None:
            raise HTTPException(409, f"realtime trial {st.trials.realtime_id} is running")
        if not st.loop.alive:
            raise HTTPException(409, "the loop process is not running; POST /api/reset restarts it")
        res = await st.call("start_identify", {"sysid": s.model_dump()})
        if not res.get("ok"):
            raise HTTPException(409, res.get("error") or "the loop refused the identification")
        # read after the answer: the loop starts the run after publishing a frame, so frames up to
        # the newest one now may predate it (read before the call, such a frame, with no trial
        # field, looked like the run's end to _follow)
        after = st.newest_loop_seq()
        jid = self._new_id("id")
        job = {"id": jid, "state": "running", "progress": 0.0, "created": time.time(), "duration_s": duration,
               "hold_deg": res.get("hold_deg"), "sysid": s.model_dump(), "error": None, "fit": None,
               "period_error_ms": None, "pose_age_ms": None,
               "proposal_id": None}
        self.jobs[jid] = job
        self.running = jid
        st.event("trial_started", f"identification {jid}", {"duration_s": duration, "axis": s.axis, "identify": jid})
        task = asyncio.get_running_loop().create_task(self._follow(job, s, after))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        self._followers[jid] = task
        task.add_done_callback(lambda _t: self._followers.pop(jid, None))
        return job

    async def _keep_claim(self) -> None:
        """While the run, its fit and its design last the server works on the seat holder's behalf:
        their claim does not lapse meanwhile (it counts again from the end)."""
        while True:
            self.st.claims.refresh()
            await asyncio.sleep(0.5)

    async def _follow(self, job: dict[str, Any], s: SysidConfig, after_seq: int) -> None:
        st = self.st
        keep = asyncio.get_running_loop().create_task(self._keep_claim())
        try:
            while True:
                await asyncio.sleep(0.2)
                if not st.loop.alive:
                    raise RuntimeError("the loop process died during the identification")
                f = st.hub.latest_frame() or {}
                tr = f.get("trial")
                if tr is None and f.get("seq", -1) <= after_seq:
                    continue
                if tr is not None and tr.get("name") == "identify" and tr.get("status") not in TERMINAL:
                    job["progress"] = float(tr.get("progress") or 0.0)
                    continue
                break
            res = await st.call("identify_result")
            if res.get("state") != "done":
                job["state"] = "cancelled" if res.get("state") == "cancelled" else "failed"
                job["error"] = res.get("error") or f"the run ended {res.get('state')}"
                return
            job["state"], job["progress"] = "analysing", 1.0
            job["period_error_ms"], job["pose_age_ms"] = res.get("period_error_ms"), res.get("pose_age_ms")
            job["fit"] = await asyncio.to_thread(_analyse, res["u_nm"], res["y_rad"], s)
            job["proposal_id"] = await self._propose(job)
            job["state"] = "done"
        except Exception as exc:
            log.exception("identification %s", job["id"])
            job["state"], job["error"] = "failed", f"{type(exc).__name__}: {getattr(exc, 'detail', exc)}"
        finally:
            keep.cancel()
            st.event("trial_finished", f"identification {job['id']}: {job['state']}", {"identify": job["id"]})
            try:
                await self._give_back()
            finally:
                self.running = None      # not before: a new run must not start under the give-back

    async def _give_back(self, timeout_s: float = 10.0) -> None:
        """The run leaves the loop idle and unowned: an operator holding the seat gets it back,
        and this returns once the server's newest frame shows it (a frame published before the
        loop applied the claim says the run's owner; docs/architecture.md §7.3)."""
        st = self.st
        if st.claims.current is None or not st.loop.alive:
            return
        try:
            await st.submit({"type": "claim", "owner": "operator"}, "server")
        except HTTPException:
            log.warning("could not give the loop back to the operator")
            return
        # the loop applies a command at the start of the period after the one it arrived in
        after = st.newest_loop_seq() + 1
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end and st.loop.alive:
            f = st.hub.latest_frame() or {}
            if f.get("seq", -1) > after and f.get("owner") == "operator":
                return
            await asyncio.sleep(0.02)
        log.warning("the loop's frames did not show the operator as owner within %.0f s", timeout_s)

    async def _propose(self, job: dict[str, Any]) -> str:
        """The design (seconds of CPU) runs in a worker thread: the event loop keeps serving the
        operator's console meanwhile (a blocked loop let the operator's claim time out)."""
        st = self.st
        params = job["fit"]["params"]
        # the pose latency in the identified delay: the newest pose's mean age at the tick in this run
        age = job.get("pose_age_ms")
        latency = 1e-3 * age["mean"] if age else st.cfg.controllers.plants[plant_name(st.cfg)].pose_latency_s
        pid = self._new_id("p")
        bad = response_problems(params, job["fit"]["frf"])
        try:
            prop = await asyncio.to_thread(design_proposal, st.cfg, params, latency, None)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            prop = {"acceptable": False, "problems": [*fit_problems(params), f"no design for this plant: {exc}"]}
        prop["problems"] = bad + prop["problems"]
        prop["acceptable"] = not prop["problems"]
        prop.update({"id": pid, "job_id": job["id"], "created": time.time(), "applied": False,
                     "plant": {k: params[k] for k in ("K_rad_per_nm", "f0_hz", "damping", "delay_s")}})
        self.proposals[pid] = prop
        self.newest_proposal = pid
        return pid

    async def cancel(self, jid: str) -> dict[str, Any]:
        """Stop a running identification (the loop goes idle); the job once it has ended."""
        job = self.job(jid)
        if self.running != jid:
            raise HTTPException(409, f"identification {jid} is not running ({job['state']})")
        res = await self.st.call("cancel_trial")
        if not res.get("ok"):
            raise HTTPException(409, res.get("error") or "the loop refused the cancel")
        task = self._followers.get(jid)
        if task is not None:     # its end: the job's state, and the loop given back to the operator
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(asyncio.shield(task), 30.0)
        return job

    def job(self, jid: str) -> dict[str, Any]:
        job = self.jobs.get(jid)
        if job is None:
            raise HTTPException(404, f"no identification with id {jid!r}")
        return job

    def proposal(self, pid: str) -> dict[str, Any]:
        prop = self.proposals.get(pid)
        if prop is None:
            raise HTTPException(404, f"no proposal with id {pid!r}")
        return prop

    # -- gains ------------------------------------------------------------------------------------
    async def apply(self, pid: str) -> dict[str, Any]:
        """The confirmed proposal ``pid`` into the loop (the route checked the seat token)."""
        prop = self.proposal(pid)
        if pid != self.newest_proposal:
            newer = self.proposals[str(self.newest_proposal)]
            raise HTTPException(409, f"proposal {pid} is stale: identification {newer['job_id']} made a newer one "
                                     f"({newer['id']})")
        if prop["applied"]:
            raise HTTPException(409, f"proposal {pid} was already applied")
        if not prop["acceptable"]:
            raise HTTPException(422, "proposal refused: " + "; ".join(prop["problems"]))
        r = prop["repetitive"]
        cmd = {"proposal_id": pid, "kp_nm_per_rad": prop["kp_nm_per_rad"], "kd_nms_per_rad": prop["kd_nms_per_rad"],
               "repetitive_gain": r["gain"], "repetitive_lead_ms": r["lead_ms"], "repetitive_window": r["window"],
               "estimator_model": prop["estimator_model"],
               "ki_nm_per_rad_s": 0.0 if prop["integral"] is None else prop["integral"]["ki_nm_per_rad_s"]}
        ack = await self.st.call("gains", cmd)
        if not ack.get("ok"):
            raise HTTPException(409, ack.get("error") or "the loop refused the gains")
        state = await self._wait_for(lambda g: g["in_effect"]["source"] == pid)
        prop["applied"] = True
        self.st.event("gains", f"applied proposal {pid}", state["in_effect"])
        return state

    async def revert(self) -> dict[str, Any]:
        before = await self.st.call("gains_state")
        prev = before.get("previous")
        if prev is None:
            raise HTTPException(409, "no earlier gains to revert to")
        ack = await self.st.call("revert_gains")
        if not ack.get("ok"):
            raise HTTPException(409, ack.get("error") or "the loop refused the revert")
        state = await self._wait_for(lambda g: g["in_effect"] == prev)
        self.st.event("gains", f"reverted to {prev['source']}", state["in_effect"])
        return state

    async def _wait_for(self, done: Any, timeout_s: float = 10.0) -> dict[str, Any]:
        """The loop's gains once ``done(state)`` (the command applies at the next period)."""
        t_end = time.monotonic() + timeout_s
        while True:
            state = await self.st.call("gains_state")
            if done(state):
                return state
            if time.monotonic() > t_end:
                raise HTTPException(504, "the loop did not report the new gains in time")
            await asyncio.sleep(0.02)


def _analyse(u_nm: list[float], y_rad: list[float], s: SysidConfig) -> dict[str, Any]:
    from control.sysid.live import analyse

    return analyse(np.asarray(u_nm), np.asarray(y_rad), s)
