"""Multisine system identification of the torque → tip-angle dynamics (paper Sec.
"Identification of the Guidewire Dynamics", Fig. sysid_beta).

- ``multisine``: ``SysidConfig``, random-phase multisine excitation, crest factor.
- ``estimate``: best linear approximation, σ_n and σ_nl (Pintelon & Schoukens 2012).
- ``fit``: weighted fit of ``e^{−sT_d} K ω0² / (s² + 2Dω0 s + ω0²)``, −3 dB bandwidth.
- ``experiment``: running an experiment on a torque → angle plant, recordings.
- ``plots``: the Bode figure (matplotlib, imported only when drawing).

Only the light modules are re-exported here (``control.config`` imports ``SysidConfig``).
"""

from control.sysid.estimate import FrfEstimate, estimate_frf
from control.sysid.multisine import SysidConfig, crest_factor, excited_lines, multisine_realisations

__all__ = ["FrfEstimate", "SysidConfig", "crest_factor", "estimate_frf", "excited_lines",
           "multisine_realisations"]
