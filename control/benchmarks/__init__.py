"""Benchmarks behind ``emns bench``: each module has ``run(quick: bool) -> dict`` of figures.

Figures are medians/percentiles of wall-clock time on this machine; the report notes the
machine.  Targets are printed beside the figures, never asserted in tests (no flaky timing).
"""

# Modules under control.benchmarks (or dotted paths elsewhere) run by `emns bench`, in order.
SUITES = [
    "control.benchmarks.magnetics",
    "control.benchmarks.allocation",
    "control.benchmarks.runtime",
    "control.benchmarks.tracking",
    "control.benchmarks.twin",
    "server.benchmarks_load",
]
