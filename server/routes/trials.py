"""``/api/trials``: submit (batch or realtime), list, inspect, download outputs, cancel; and
``/api/trials/presets``, the specs in ``config/trials/``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from fastapi import FastAPI, HTTPException
from fastapi.responses import FileResponse
from pydantic import ValidationError

from control.trials import TrialSpec
from server.app import Ack, ApiKey, Body, ServerState, TrialCreated, TrialRecord
from server.registry import TERMINAL


class TrialPreset(Body):
    """One spec file of ``config/trials/``: its ``name``, the file name, the leading comment as
    one line (what it reproduces) and the spec exactly as written in the file."""

    name: str
    file: str
    description: str
    spec: dict[str, Any]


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


class TrialRequest(TrialSpec):
    """A trial spec (docs/architecture.md §7.2) plus ``realtime``: true drives the live system (refused while an
    operator holds it), false runs a separate batch twin as fast as possible."""


def add_trial_routes(app: FastAPI, st: ServerState) -> None:
    def record(tid: str) -> dict[str, Any]:
        rec = st.registry.get(tid)
        if rec is None:
            raise HTTPException(404, f"no trial with id {tid!r}")
        return rec

    @app.post("/api/trials", response_model=TrialCreated)
    async def submit(body: TrialRequest, _: ApiKey) -> TrialCreated:
        spec = body.model_dump(mode="json")
        if body.realtime:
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
            st.trials.realtime_started(tid)
            st.event("trial_started", tid, {"name": body.name, "realtime": True})
            return TrialCreated(id=tid)
        tid = st.registry.create(body.name, spec, realtime=False)
        st.trials.submit_batch(tid)
        return TrialCreated(id=tid)

    @app.get("/api/trials/presets", response_model=list[TrialPreset])
    async def presets() -> list[dict[str, Any]]:
        try:
            return load_presets(st.cfg.resolve("trials"))
        except ValueError as exc:
            raise HTTPException(500, str(exc)) from None

    @app.get("/api/trials", response_model=list[TrialRecord])
    async def list_trials() -> list[dict[str, Any]]:
        return st.registry.list()

    @app.get("/api/trials/{tid}", response_model=TrialRecord)
    async def get_trial(tid: str) -> dict[str, Any]:
        return record(tid)

    def output(tid: str, key: str, filename: str, media: str) -> FileResponse:
        rec = record(tid)
        path = None
        if rec.get("paths") and rec["paths"].get(key):
            path = Path(rec["paths"][key])
        elif rec.get("out_dir"):
            path = Path(rec["out_dir"]) / filename
        if path is None or not path.is_file():
            raise HTTPException(404, f"trial {tid} has no {filename} (status {rec['status']})")
        return FileResponse(path, media_type=media, filename=f"{rec['name']}_{filename}")

    @app.get("/api/trials/{tid}/timeseries", response_class=FileResponse)
    async def timeseries(tid: str) -> FileResponse:
        return output(tid, "timeseries", "timeseries.csv", "text/csv")

    @app.get("/api/trials/{tid}/recording", response_class=FileResponse)
    async def recording(tid: str) -> FileResponse:
        return output(tid, "recording", "recording.mcap", "application/octet-stream")

    @app.get("/api/trials/{tid}/figure", response_class=FileResponse)
    async def figure(tid: str) -> FileResponse:
        return output(tid, "figure", "figure.png", "image/png")

    @app.post("/api/trials/{tid}/cancel", response_model=Ack)
    async def cancel(tid: str, _: ApiKey) -> Ack:
        rec = record(tid)
        if rec["status"] in TERMINAL:
            raise HTTPException(409, f"trial {tid} is already {rec['status']}")
        if rec["realtime"]:
            if st.trials.realtime_id != tid:
                raise HTTPException(409, f"trial {tid} is not the running realtime trial")
            res = await st.call("cancel_trial")
            if not res.get("ok"):
                raise HTTPException(409, res.get("error"))
        elif not st.trials.cancel(tid):
            raise HTTPException(409, f"trial {tid} is not queued or running here")
        st.event("trial_cancel", tid)
        return Ack(ok=True)
