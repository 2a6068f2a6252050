"""The ``fluoroscopy:`` configuration: a biplane C-arm around the eMNS workspace.

Defaults are those of a typical clinical biplane angiography system (flat-panel detectors,
e.g. the Siemens Artis zee / Philips Azurion class): source-to-image distance 1.20 m,
source-to-isocentre 0.785 m, 154 µm detector pixels read out 2×2 binned in fluoroscopy
(0.308 mm), a 30 cm × 30 cm field, 7.5 or 15 frames/s.  Dose is the air kerma per frame at
the detector, behind the patient (which the automatic dose control holds constant); pulsed
fluoroscopy runs at some 10–40 nGy per frame there, 30 nGy by default.
At ~60 keV effective energy, 1 nGy of air kerma is ≈ 150 photons per mm², and the panel detects
≈ 70 % of them.  Linear attenuation at that energy: NdFeB magnet ≈ 2.2 /mm, nitinol wire
≈ 1.0 /mm, stainless-steel fiducial beads ≈ 3.0 /mm.
"""

from __future__ import annotations

from pydantic import Field

from control.pose_source import max_pose_age_ms, pose_loss_floor_ms
from control.schema import StrictModel


class CArmViewConfig(StrictModel):
    """One X-ray view: the source direction seen from the isocentre, as azimuth about W's z axis
    and elevation from W's x–y plane (deg).  The detector faces the source across the isocentre."""

    name: str
    azimuth_deg: float = Field(ge=-180.0, le=180.0)
    elevation_deg: float = Field(0.0, ge=-60.0, le=60.0)


class FluoroscopyConfig(StrictModel):
    """Biplane C-arm, dose and pipeline settings (SI units unless the name says otherwise)."""

    views: tuple[CArmViewConfig, CArmViewConfig] = (
        CArmViewConfig(name="AP", azimuth_deg=-90.0),      # source at −y_W, beam along +y_W
        CArmViewConfig(name="LAT-CRA45", azimuth_deg=180.0, elevation_deg=45.0),
    )
    """Frontal and lateral: the lateral beam is angulated 45° because the magnet's axis lies along
    the holder's (close to W's x in the default set-up), and a beam along it sees the magnet end-on."""
    isocentre_w_m: tuple[float, float, float] = (0.0, 0.0, 0.44)
    """Where both beams cross, in W (the middle of the paper's 0.30–0.55 m workspace)."""
    source_isocentre_m: float = Field(0.785, gt=0.1, le=2.0)
    source_detector_m: float = Field(1.20, gt=0.2, le=2.5)
    pixel_pitch_m: float = Field(308e-6, gt=1e-5, le=2e-3)
    detector_px: int = Field(960, ge=64, le=4096)
    """Square detector side in (binned) pixels: 960 × 0.308 mm ≈ 30 cm."""
    frame_rate_hz: float = Field(15.0, ge=1.0, le=30.0)
    """Pulsed fluoroscopy frame rate (clinically 7.5 or 15 frames/s)."""
    latency_s: float = Field(0.060, ge=0.0, le=0.5)
    """Exposure to pose: readout, transfer and reconstruction (a flat-panel fluoroscopy chain's
    typical 50–80 ms)."""
    dose_ngy_per_frame: float = Field(30.0, gt=0.0, le=1000.0)
    photons_per_mm2_per_ngy: float = Field(150.0, gt=0.0)
    detector_efficiency: float = Field(0.7, gt=0.0, le=1.0)
    mu_magnet_per_m: float = Field(2200.0, gt=0.0)
    mu_wire_per_m: float = Field(1000.0, gt=0.0)
    mu_bead_per_m: float = Field(3000.0, gt=0.0)
    wire_diameter_m: float = Field(0.2e-3, gt=0.0, le=2e-3)
    wire_length_m: float = Field(0.04, ge=0.0, le=0.5)
    """Length of guidewire drawn behind the magnet (m)."""
    bead_radius_m: float = Field(1.0e-3, gt=0.0, le=5e-3)
    fiducials_w_m: tuple[tuple[float, float, float], ...] = (
        (0.04, 0.03, 0.40), (-0.035, 0.045, 0.46), (0.03, -0.04, 0.49), (-0.045, -0.03, 0.42), (0.0, 0.05, 0.52))
    """Radiopaque beads at known positions in W (on the phantom frame), seen by both views."""
    carm_placement_error_m: float = Field(0.005, ge=0.0, le=0.05)
    carm_placement_error_deg: float = Field(1.0, ge=0.0, le=10.0)
    """How far the real C-arm sits from its nominal placement (1σ, twin only): registration to
    the eMNS through the fiducials removes it."""
    worker: bool | None = None
    """Render and reconstruct in the exposure worker process (``control/camera_worker.py``);
    None: in real time yes, in batch no (the in-period path is the deterministic one)."""

    def max_pose_age_ms(self) -> float:
        """The oldest a fluoroscopy pose gets before the next one arrives (ms); see
        ``control.pose_source.max_pose_age_ms``."""
        return max_pose_age_ms(self.frame_rate_hz, self.latency_s)

    def pose_loss_floor_ms(self) -> float:
        """The pose-loss limit that tolerates one missed frame (ms); see
        ``control.pose_source.pose_loss_floor_ms``."""
        return pose_loss_floor_ms(self.frame_rate_hz, self.latency_s)

    roi_px: int = Field(160, ge=32, le=1024)
    """Side of the region rendered and searched around the predicted tip (px)."""
    magnet_threshold: float = Field(0.55, gt=0.0, le=5.0)
    """Log-attenuation −ln(I/I_open) above which a pixel belongs to the magnet (the wire stays below)."""
    measurement_noise_rad: float | None = Field(None, gt=0.0, le=0.2)
    """The tip-angle noise (1σ per axis, rad) the Kalman filter and the gain design assume for a
    fluoroscopy pose, in place of ``estimator.measurement_noise_rad`` (the cameras').  None: the
    reconstruction's accuracy measured at this dose and geometry
    (``control.fluoroscopy.accuracy.direction_noise_rad``)."""
