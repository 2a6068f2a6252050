"""The one strict base for every config model, wire message and REST body, with the shared field
types and the one formatter of validation errors (docs/architecture.md §7).

Policy: unknown keys are errors (``extra="forbid"``), models are immutable, and non-finite numbers
are rejected.  Responses that may legitimately carry ``inf``/``nan`` (timing statistics before the
first sample) derive from :class:`StrictResponse`.  This module imports nothing from the project, so
any layer can use it without an import cycle.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, ValidationError


class StrictModel(BaseModel):
    """Base of every config model, message and request body: unknown keys and non-finite numbers
    are errors; instances are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class StrictResponse(BaseModel):
    """Base of response bodies: unknown keys are errors, but ``inf``/``nan`` may be reported."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=True)


def check_rotation(v: list[list[float]]) -> list[list[float]]:
    """A proper rotation matrix: 3×3, orthonormal to 1e-6, det = +1."""
    r = np.asarray(v, dtype=float)
    if r.shape != (3, 3):
        raise ValueError("rotation must be a 3x3 matrix")
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0.999:
        raise ValueError("rotation must be a proper rotation matrix (orthonormal, det = +1)")
    return v


Rotation3 = Annotated[list[list[float]], AfterValidator(check_rotation)]
"""A 3×3 rotation matrix as nested lists (row-major), validated by :func:`check_rotation`."""


def format_validation_error(exc: ValidationError, prefix: str = "") -> str:
    """``loc: message; loc: message`` for every error of a pydantic validation."""
    return "; ".join(f"{prefix}{'.'.join(str(x) for x in e['loc'])}: {e['msg']}" for e in exc.errors())


__all__ = ["Rotation3", "StrictModel", "StrictResponse", "check_rotation", "format_validation_error"]
