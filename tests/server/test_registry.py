"""Trial registry: lifecycle, persistence across reopen, recovery of interrupted trials."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.registry import TrialRegistry


def test_lifecycle_and_restart(tmp_path: Path) -> None:
    db = tmp_path / "reg.sqlite"
    reg = TrialRegistry(db)
    a = reg.create("a", {"name": "a", "duration_s": 2}, realtime=False, out_dir=tmp_path / "a")
    b = reg.create("b", {"name": "b"}, realtime=True)
    c = reg.create("c", {"name": "c"}, realtime=False)
    reg.start(a)
    reg.progress(a, 0.5)
    assert reg.get(a)["status"] == "running" and reg.get(a)["progress"] == 0.5
    reg.finish(a, "done", metrics={"rmse_deg": {"alpha": 0.1}}, paths={"timeseries": "x.csv"})
    reg.start(b)
    reg.progress(b, 0.25)
    with pytest.raises(ValueError):
        reg.finish(c, "running")  # type: ignore[arg-type]
    reg.close()                    # the server "dies" with b running and c queued

    reg2 = TrialRegistry(db)
    assert sorted(reg2.recover()) == sorted([b, c])
    ra, rb, rc = reg2.get(a), reg2.get(b), reg2.get(c)
    assert ra["status"] == "done" and ra["progress"] == 1.0 and ra["metrics"] == {"rmse_deg": {"alpha": 0.1}}
    assert ra["spec"] == {"name": "a", "duration_s": 2} and ra["paths"] == {"timeseries": "x.csv"}
    assert rb["status"] == "failed" and "interrupted" in rb["error"] and rb["realtime"] is True
    assert rc["status"] == "failed"
    assert [r["id"] for r in reg2.list()] == [c, b, a]
    assert reg2.get("nope") is None
    assert reg2.recover() == []
