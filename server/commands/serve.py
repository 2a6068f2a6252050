"""``emns serve``: the console (REST + WebSockets + web/ on --port, viser 3D on --viser-port) on
the configured backend (the digital twin by default), with the loop in its own process."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    from server.cli import add_config_arg

    p = sub.add_parser("serve", help="start the console: REST/WebSocket API, web console, viser 3D view")
    add_config_arg(p)
    p.add_argument("--host", default=None, help="bind address (default server.host = 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="HTTP port (default server.port = 8000)")
    p.add_argument("--viser-port", type=int, default=None, help="viser 3D view port (default 8080)")
    p.add_argument("--no-viser", action="store_true", help="do not start the viser 3D view")
    p.add_argument("--foxglove-port", type=int, default=None,
                   help="Foxglove WebSocket port, view only (default server.foxglove_port = 8765; 0 = off)")
    p.add_argument("--record-dir", type=Path, default=None, help="recordings, trial outputs and the registry")
    p.add_argument("--log-level", default="warning", choices=["critical", "error", "warning", "info", "debug"])
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import logging
    import sys

    import uvicorn

    from server.app import create_app
    from server.config import load_app_config

    extra: dict = {}
    for key, val in (("host", args.host), ("port", args.port), ("viser_port", args.viser_port),
                     ("foxglove_port", args.foxglove_port),
                     ("record_dir", None if args.record_dir is None else str(args.record_dir))):
        if val is not None:
            extra[key] = val
    if args.no_viser:
        extra["viser_enabled"] = False
    cfg = load_app_config(args.config, {"server": extra} if extra else None)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    app = create_app(cfg)
    s = cfg.server
    fox = f"Foxglove on ws://{s.host}:{s.foxglove_port}; " if s.foxglove_port else ""
    print(f"emns serve: console on http://{s.host}:{s.port}  (viser 3D view on port {s.viser_port}; {fox}"
          f"recording to {Path(s.record_dir).resolve()})", flush=True)
    # Threads of this process (asyncio, telemetry hub, viser) hand the GIL over within 1 ms, not 5.
    sys.setswitchinterval(0.001)
    # No permessage-deflate: compressing every telemetry frame for every client costs more CPU
    # than its bandwidth saves (a few hundred kB/s per client).
    uvicorn.run(app, host=s.host, port=s.port, log_level=args.log_level, ws_max_size=s.max_body_bytes,
                ws_per_message_deflate=False)
    return 0
