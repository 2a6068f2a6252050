"""WebSocket endpoints: ``/ws/telemetry`` (read-only, credit flow control) and ``/ws/operator``
(the operator's commands, each acked)."""
