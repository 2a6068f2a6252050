"""Field model of the eMNS: MPEM evaluation, YAML I/O, wrench and allocation matrices."""

from control.magnetics.mpem import (
    CoilSources,
    MpemModel,
    gradient_five,
    gradient_from_five,
    load_mpem,
    save_mpem,
    source_field_gradient,
)
from control.magnetics.wrench import (
    allocation_from_actuation,
    allocation_matrix,
    effective_torque,
    m_b,
    m_g,
    torque_jacobian,
    wrench_matrix,
)

__all__ = [
    "CoilSources",
    "MpemModel",
    "allocation_from_actuation",
    "allocation_matrix",
    "effective_torque",
    "gradient_five",
    "gradient_from_five",
    "load_mpem",
    "m_b",
    "m_g",
    "save_mpem",
    "source_field_gradient",
    "torque_jacobian",
    "wrench_matrix",
]
