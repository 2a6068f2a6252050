"""``/api/trials``: submit (batch or realtime), list, inspect, download outputs, cancel; and
``/api/trials/presets``, the specs in ``config/trials/``.

Cancel (``POST /api/trials/{id}/cancel``, API key when configured): 200 when the cancel reached
a trial that was still queued or running; 409 when the trial had already ended, including one
that the loop has just finished and whose result the server is still recording (the detail says
how it ended).  A realtime trial answered 200 ends ``cancelled``; a running batch trial stops at
its worker's next period (``cancelled``) unless it completed first.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse
from pydantic import ValidationError

from control.trials import TrialSpec
from server.deps import ApiKey, State
from server.models import Ack, TrialCreated, TrialPreset, TrialRecord, TrialRequest
from server.registry import TERMINAL
from server.state import ServerState

router = APIRouter(prefix="/api/trials", tags=["trials"])


def leading_comment(text: str) -> str:
    """The ``#`` lines that open a YAML file, joined into one line."""
    parts = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        parts.append(line.lstrip("#").strip())
    return " ".join(p for p in parts if p)


def load_presets(directory: Path) -> list[dict[str, Any]]:
    """Every ``*.yaml`` trial spec in ``directory`` (sorted by file name), each validated as a
    TrialSpec; a file that does not parse or validate raises ValueError naming it."""
    out = []
    for f in sorted(Path(directory).glob("*.yaml")):
        text = f.read_text()
        try:
            spec = yaml.safe_load(text)
            if not isinstance(spec, dict):
                raise ValueError("a trial spec must be a mapping")
            TrialSpec.model_validate(spec)
        except (yaml.YAMLError, ValueError, ValidationError) as exc:
            raise ValueError(f"trial preset {f.name}: {exc}") from None
        out.append({"name": spec["name"], "file": f.name, "description": leading_comment(text), "spec": spec})
    return out


def _record(st: ServerState, tid: str) -> dict[str, Any]:
    rec = st.registry.get(tid)
    if rec is None:
        raise HTTPException(404, f"no trial with id {tid!r}")
    return rec


async def _start_realtime(st: ServerState, body: TrialRequest, spec: dict[str, Any]) -> str:
    if st.claims.current is not None:
        raise HTTPException(409, f"operator {st.claims.current.name!r} holds the live system: "
                                 "release it or run the trial with realtime: false")
    if st.trials.realtime_id is not None:
        raise HTTPException(409, f"realtime trial {st.trials.realtime_id} is still running")
    if not st.loop.alive:
        raise HTTPException(409, "the loop process is not running; POST /api/reset restarts it")
    tid = st.registry.create(body.name, spec, realtime=True)
    out_dir = st.trials.out_dir(tid)
    st.registry.set_out_dir(tid, out_dir)
    try:
        res = await st.call("start_trial", {"spec": spec, "out_dir": str(out_dir)})
    except HTTPException as exc:
        st.registry.finish(tid, "failed", error=str(exc.detail))
        raise
    if not res.get("ok"):
        st.registry.finish(tid, "failed", error=res.get("error"))
        raise HTTPException(409, res.get("error") or "the loop refused the trial")
    st.registry.start(tid)
    # Frames up to the newest one published now may predate the driver (the loop attaches it
    # after publishing a frame); only later frames can tell that the driver has gone.
    st.trials.realtime_started(tid, after_seq=st.newest_loop_seq())
    st.event("trial_started", tid, {"name": body.name, "realtime": True})
    return tid


@router.post("", response_model=TrialCreated)
async def submit(st: State, body: TrialRequest, _: ApiKey) -> TrialCreated:
    spec = body.model_dump(mode="json")
    if body.realtime:
        return TrialCreated(id=await _start_realtime(st, body, spec))
    tid = st.registry.create(body.name, spec, realtime=False)
    st.trials.submit_batch(tid)
    return TrialCreated(id=tid)


@router.get("/presets", response_model=list[TrialPreset])
async def presets(st: State) -> list[dict[str, Any]]:
    try:
        return load_presets(st.cfg.resolve("trials"))
    except ValueError as exc:
        raise HTTPException(500, str(exc)) from None


@router.get("", response_model=list[TrialRecord])
async def list_trials(st: State) -> list[dict[str, Any]]:
    return st.registry.list()


@router.get("/{tid}", response_model=TrialRecord)
async def get_trial(st: State, tid: str) -> dict[str, Any]:
    return _record(st, tid)


def _output(st: ServerState, tid: str, key: str, filename: str, media: str) -> FileResponse:
    rec = _record(st, tid)
    path = None
    if rec.get("paths") and rec["paths"].get(key):
        path = Path(rec["paths"][key])
    elif rec.get("out_dir"):
        path = Path(rec["out_dir"]) / filename
    if path is None or not path.is_file():
        raise HTTPException(404, f"trial {tid} has no {filename} (status {rec['status']})")
    return FileResponse(path, media_type=media, filename=f"{rec['name']}_{filename}")


@router.get("/{tid}/timeseries", response_class=FileResponse)
async def timeseries(st: State, tid: str) -> FileResponse:
    return _output(st, tid, "timeseries", "timeseries.csv", "text/csv")


@router.get("/{tid}/recording", response_class=FileResponse)
async def recording(st: State, tid: str) -> FileResponse:
    return _output(st, tid, "recording", "recording.mcap", "application/octet-stream")


@router.get("/{tid}/figure", response_class=FileResponse)
async def figure(st: State, tid: str) -> FileResponse:
    return _output(st, tid, "figure", "figure.png", "image/png")


@router.post("/{tid}/cancel", response_model=Ack)
async def cancel(st: State, tid: str, _: ApiKey) -> Ack:
    rec = _record(st, tid)
    if rec["status"] in TERMINAL:
        raise HTTPException(409, f"trial {tid} has already ended ({rec['status']})")
    if rec["realtime"]:
        if st.trials.realtime_id != tid:
            # the loop has finished it; the manager is still writing its outputs and record
            raise HTTPException(409, f"trial {tid} has already ended; its result is being recorded")
        res = await st.call("cancel_trial")
        if not res.get("ok"):
            raise HTTPException(409, res.get("error") or "the loop refused the cancel")
        # the loop answers cancel_trial after the driver has either been cancelled or finished
        # earlier in that period: its state says which
        final = (await st.call("trial_result")).get("state")
        if final != "cancelled":
            raise HTTPException(409, f"trial {tid} has already ended ({final})")
    elif not st.trials.cancel(tid):
        status = (st.registry.get(tid) or rec)["status"]
        if status in TERMINAL:
            raise HTTPException(409, f"trial {tid} has already ended ({status})")
        raise HTTPException(409, f"trial {tid} is not queued or running here")
    st.event("trial_cancel", tid)
    return Ack(ok=True)
