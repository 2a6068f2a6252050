"""Benchmarks behind ``emns bench`` (outside the installed packages: run from the repository).
Each suite module has ``run(quick: bool, config_overlays: list | None) -> dict`` of figures
(``server`` and ``console`` also take ``duration_s``).

Figures are medians/percentiles of wall-clock time on this machine; the report notes the
machine.  Targets are printed beside the figures, never asserted in tests (no flaky timing).
"""

# Suites run by `emns bench`, in order (`--only NAME ...` picks by these names).
SUITES = ["magnetics", "allocation", "runtime", "tracking", "twin", "server", "console", "fluoro"]
