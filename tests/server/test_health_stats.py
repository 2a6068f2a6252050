"""``/api/health`` answers the newest stats the loop pushed, with their age, also while the loop
cannot answer anything (issue #13: the former 0.5 s round trip came back null under load).

A real loop process (``server.loop_process``) is started and then stopped with SIGSTOP: the
loop is alive but answers nothing, the hardest case of a busy loop."""

from __future__ import annotations

import asyncio
import os
import signal
from pathlib import Path

from control.config import deep_merge
from server.config import load_app_config
from server.routes.health import health
from server.state import ServerState
from tests.harness import LOADED_MACHINE, wait_for


def test_health_keeps_the_newest_stats_with_their_age_while_the_loop_is_stopped(tmp_path: Path) -> None:
    cfg = load_app_config(extra=deep_merge(LOADED_MACHINE, {
        "loop": {"pose_source": "twin_pose"},
        "server": {"record_dir": str(tmp_path), "viser_enabled": False, "record_live": False}}))
    st = ServerState(cfg, start_loop=False)
    st.loop.start()
    try:
        def pushed() -> tuple[dict, float] | None:
            got = st.loop.latest_stats()
            return got if got is not None and got[0]["periods"] > 0 else None

        wait_for(pushed, 60.0, what="the loop's first stats")
        pid = st.loop.pid
        assert pid is not None
        os.kill(pid, signal.SIGSTOP)
        try:
            # older than the former round trip's 0.5 s timeout and than two push periods
            wait_for(lambda: st.loop.latest_stats()[1] > 1.2, 30.0, what="stats 1.2 s old")
            h = asyncio.run(health(st))
        finally:
            os.kill(pid, signal.SIGCONT)
        assert h.loop.alive and h.loop.stats is not None, h.loop
        assert h.loop.stats["periods"] > 0 and "compute_ms" in h.loop.stats and "sections_us" in h.loop.stats
        assert h.loop.stats_age_s is not None and h.loop.stats_age_s > 1.2
        # running again: newer stats (more periods) arrive, younger than one push period plus slack
        stopped_at = h.loop.stats["periods"]
        wait_for(lambda: (p := pushed()) is not None and p[0]["periods"] > stopped_at and p[1] < 1.0, 30.0,
                 what="fresh stats after SIGCONT")
        h2 = asyncio.run(health(st))
        assert h2.loop.stats is not None and h2.loop.stats["periods"] > stopped_at
    finally:
        st.loop.close()
        st.trials.close()
        st.registry.close()
