"""The trial registry: one SQLite table of submitted trials that survives server restarts.

Every write is committed before the call returns (so an acknowledged submission is never
lost); the database runs in WAL mode with ``synchronous=FULL``.  On start-up, trials left
``running`` or ``queued`` by a server that died are marked ``failed`` with an "interrupted"
error (:meth:`TrialRegistry.recover`).  Thread-safe (one connection behind a lock).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Literal

TrialStatus = Literal["queued", "running", "done", "failed", "cancelled"]
TERMINAL: frozenset[str] = frozenset({"done", "failed", "cancelled"})

_SCHEMA = """
CREATE TABLE IF NOT EXISTS trials (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    spec_json TEXT NOT NULL,
    realtime INTEGER NOT NULL,
    status TEXT NOT NULL,
    progress REAL NOT NULL DEFAULT 0.0,
    created_at REAL NOT NULL,
    started_at REAL,
    finished_at REAL,
    metrics_json TEXT,
    out_dir TEXT,
    paths_json TEXT,
    error TEXT
)
"""


class TrialRegistry:
    """SQLite-backed trial records (times are Unix seconds)."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute(_SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _exec(self, sql: str, args: tuple = ()) -> sqlite3.Cursor:
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                cur = self._db.execute(sql, args)
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            return cur

    def recover(self) -> list[str]:
        """Mark trials a dead server left running/queued as failed; returns their ids."""
        with self._lock:
            ids = [r["id"] for r in self._db.execute(
                "SELECT id FROM trials WHERE status IN ('running', 'queued')")]
        now = time.time()
        for tid in ids:
            self._exec("UPDATE trials SET status='failed', finished_at=?, error=? WHERE id=?",
                       (now, "interrupted: the server stopped before the trial finished", tid))
        return ids

    def create(self, name: str, spec: dict[str, Any], realtime: bool, out_dir: Path | str | None = None) -> str:
        tid = uuid.uuid4().hex[:12]
        self._exec("INSERT INTO trials (id, name, spec_json, realtime, status, progress, created_at, out_dir) "
                   "VALUES (?, ?, ?, ?, 'queued', 0.0, ?, ?)",
                   (tid, name, json.dumps(spec, allow_nan=False), int(realtime), time.time(),
                    None if out_dir is None else str(out_dir)))
        return tid

    def set_out_dir(self, tid: str, out_dir: Path | str) -> None:
        self._exec("UPDATE trials SET out_dir=? WHERE id=?", (str(out_dir), tid))

    def start(self, tid: str) -> None:
        self._exec("UPDATE trials SET status='running', started_at=? WHERE id=? AND status='queued'",
                   (time.time(), tid))

    def progress(self, tid: str, frac: float) -> None:
        frac = min(max(float(frac), 0.0), 1.0)
        self._exec("UPDATE trials SET progress=? WHERE id=? AND status='running'", (frac, tid))

    def finish(self, tid: str, status: TrialStatus, metrics: dict[str, Any] | None = None,
               paths: dict[str, str] | None = None, error: str | None = None) -> None:
        if status not in TERMINAL:
            raise ValueError(f"finish() needs a terminal status, got {status!r}")
        self._exec("UPDATE trials SET status=?, finished_at=?, metrics_json=?, paths_json=?, error=?, "
                   "progress=CASE WHEN ?='done' THEN 1.0 ELSE progress END WHERE id=?",
                   (status, time.time(), None if metrics is None else json.dumps(metrics, allow_nan=False),
                    None if paths is None else json.dumps(paths), error, status, tid))

    def get(self, tid: str) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM trials WHERE id=?", (tid,)).fetchone()
        return None if row is None else _row(row)

    def list(self, limit: int = 200) -> list[dict[str, Any]]:
        with self._lock:
            rows = self._db.execute("SELECT * FROM trials ORDER BY created_at DESC LIMIT ?", (limit,)).fetchall()
        return [_row(r) for r in rows]


def _row(row: sqlite3.Row) -> dict[str, Any]:
    d = dict(row)
    d["spec"] = json.loads(d.pop("spec_json"))
    m = d.pop("metrics_json")
    d["metrics"] = None if m is None else json.loads(m)
    p = d.pop("paths_json")
    d["paths"] = None if p is None else json.loads(p)
    d["realtime"] = bool(d["realtime"])
    return d
