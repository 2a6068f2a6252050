"""The console's configuration: the control configuration plus its ``server:`` section.

:class:`AppConfig` extends ``control.config.Config`` (the control layer knows nothing of the
server; it carries the ``server:`` mapping of ``config/default.yaml`` unvalidated) and validates
that section as :class:`ServerConfig`.  Defaults bind to 127.0.0.1 only.  The optional API key
guards ``POST /api/operator/claim`` (and trial submission); it is read from the environment
variable ``api_key_env`` or the file ``api_key_file`` and never logged or returned by
``GET /api/config``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field

from control.config import Config, config_from_dict, load_config
from control.schema import StrictModel


class ServerConfig(StrictModel):
    """Server, viser view, recorder and trial registry settings (units in the names)."""

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    viser_enabled: bool = True
    viser_host: str = "127.0.0.1"
    viser_port: int = Field(8080, ge=0, le=65535)
    # Recordings (MCAP) of live sessions and trial outputs; relative to the working directory.
    record_dir: Path = Path("runs")
    record_live: bool = True
    registry_file: str = "trials.sqlite"          # inside record_dir unless absolute
    claim_timeout_s: float = Field(10.0, gt=0.0, le=3600.0)
    api_key_env: str | None = None                # name of an environment variable holding the key
    api_key_file: Path | None = None              # or a file holding it (first line)
    max_body_bytes: int = Field(65536, ge=256, le=16 * 1024 * 1024)
    telemetry_max_hz: float = Field(60.0, gt=0.0, le=200.0)
    telemetry_initial_credit: int = Field(2, ge=1, le=1000)
    telemetry_max_credit: int = Field(120, ge=1, le=10000)
    viser_max_hz: float = Field(30.0, gt=0.0, le=120.0)
    # Foxglove WebSocket protocol (view only) on the console's bind address; 0 = off.
    foxglove_port: int = Field(8765, ge=0, le=65535)
    foxglove_max_hz: float = Field(20.0, gt=0.0, le=100.0)
    # Foxglove well-known channels (/tf, /scene, plots, /log) in recordings, beside the JSON ones.
    record_foxglove: bool = True
    loop_call_timeout_s: float = Field(2.0, gt=0.0, le=60.0)
    loop_start_timeout_s: float = Field(60.0, gt=0.0, le=600.0)
    loop_auto_restart: bool = False               # restart a dead loop without waiting for POST /api/reset
    loop_seed: int = 0
    # Scheduling of the loop process: "realtime" asks for SCHED_FIFO at loop_rt_priority (falls back
    # to nice -10, then to normal, when not permitted), "nice" for nice -10 only (a shared machine
    # running several consoles); /api/health reports what it got.
    loop_priority: Literal["realtime", "nice", "normal"] = "realtime"
    loop_rt_priority: int = Field(10, ge=1, le=99)
    # Test-only: accept {"type": "fault_knobs", ...} on POST /api/debug/fault_knobs (twin only).
    allow_fault_injection: bool = False
    batch_trial_workers: int = Field(1, ge=1, le=8)
    recording_flush_s: float = Field(0.5, gt=0.0, le=1.0)
    # The session timeline (server/events.py): events kept in memory, and the debouncing of the
    # constraint-activity episodes (an episode lasts at least min_on; gaps shorter than min_off join).
    events_max: int = Field(2000, ge=10, le=100000)
    constraint_min_on_s: float = Field(0.05, ge=0.0, le=10.0)
    constraint_min_off_s: float = Field(0.25, ge=0.0, le=10.0)


class AppConfig(Config):
    """The whole system as the console runs it: ``server:`` validated."""

    server: ServerConfig = ServerConfig()  # type: ignore[assignment]


def load_app_config(overlays: list[Path | str] | None = None, extra: dict[str, Any] | None = None) -> AppConfig:
    """``control.config.load_config`` validated as :class:`AppConfig` (ConfigError names bad keys)."""
    return load_config(overlays, extra, model=AppConfig)


def app_config(cfg: Config) -> AppConfig:
    """``cfg`` as an :class:`AppConfig` (validating its ``server:`` section if it is a plain Config)."""
    if isinstance(cfg, AppConfig):
        return cfg
    return config_from_dict(cfg.model_dump(mode="json"), AppConfig)
