# emns-console — the whole system. Every `emns` command takes --config PATH to deep-merge an
# overlay onto this file. Units are in the key names; relative paths are relative to config/.

magnetics:
  # The field model the controller allocates with (MPEM YAML, Tesla framework layout).
  model_file: navion/Navion_2_Calibration_24-02-2020.yaml
  # MPEM frame -> world frame W (centre of the coil cover, z into the workspace):
  # x_W = x, y_W = z, z_W = 0.20 - y  (data/navion/README.md).
  mpem_to_world:
    rotation: [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    translation_m: [0.0, 0.0, 0.20]

coils:
  n_coils: 3
  current_limit_a: 45.0          # the paper's hardware limit per coil
  resistance_ohm: 7.5            # Navion_2_params.yaml
  slew_limit_a_per_s: 3000.0     # device-layer slew limit
  inductance_h: 0.15             # coil inductance and drive bus voltage: the supervisor keeps every
  bus_voltage_v: 400.0           # change within (V_bus - R|i|)/L (x headroom), what the drive can follow
  voltage_headroom: 0.8

tip:
  m_abs_am2: 5.5e-4              # b_r V / mu0, V = 2.47 mm^3, b_r = 0.28 T
  lever_m: 0.010                 # characteristic lever arm l (r ≈ l n)
  magnet_length_m: 0.009
  magnet_diameter_m: 0.0006

holder:
  # Holder frame H in W. Rest direction e_Hz along x_W (parallel to the cover, horizontal),
  # e_Hx vertical (y_W), e_Hy = cover normal: alpha moves the tip in the vertical plane
  # parallel to the cover, beta in the horizontal plane (paper Sec. allocation experiments).
  world_from_holder:
    rotation: [[0, 0, 1], [1, 0, 0], [0, 1, 0]]
    translation_m: [0.0, 0.0, 0.437]

allocation:
  method: constrained            # constrained | pinv | clip
  epsilon: 1.0e-6                # regularisation of Eq. regularized_allocation
  model_cache_tol_m: 0.00025     # A(p) re-evaluated beyond this move, first order in between (0: every period)

server:
  host: 127.0.0.1                # bind address (console reachable from this machine only)
  port: 8000                     # REST + WebSockets + web console
  viser_port: 8080               # viser 3D view (view-only)
  record_dir: runs               # MCAP recordings, trial outputs and the trial registry
  claim_timeout_s: 10.0          # operator claim released after this long without a message
  max_body_bytes: 65536          # larger request bodies are refused (413)
  telemetry_max_hz: 60.0         # /ws/telemetry rate cap per client
  viser_max_hz: 30.0             # 3D view update rate cap
  allow_fault_injection: false   # test-only twin fault knobs over REST (never on hardware)

cameras:
  # Stereo tip tracking cameras (paper Sec. Tracking): driver type twin | opencv | basler.
  # Calibrations: OpenCV convention, holder -> camera (x_cam = R x_H + t, metres). The shipped
  # ones are the twin's: two roughly orthogonal views, 0.30/0.32 m from the holder origin.
  type: twin
  rate_hz: 100.0                 # 100 Hz, or 15 Hz (clinical fluoroscopy rate)
  latency_s: 0.004               # capture (mid-exposure) -> frame delivered to the tracker: a USB3
                                 # camera's readout + transfer, and what the paper's identified
                                 # T_d = 15 ms (water) leaves after the 5 ms command hold and the
                                 # 6.5 ms amplifier (control/twin/delays.py). The twin's cameras
                                 # deliver after it too (unless twin.cameras.latency_s is set).
  left:
    width: 1440
    height: 1080
    K: [[3000.0, 0.0, 716.3], [0.0, 3000.0, 543.8], [0.0, 0.0, 1.0]]
    dist: [-0.08, 0.05, 0.0004, -0.0003, 0.0]
    R: [[-0.998752339, -0.049937617, 0.000000000], [-0.004141955, 0.082839096, 0.996554328], [-0.049765548, 0.995310966, -0.082942580]]
    t: [-0.000000000, 0.000000000, 0.301413337]
  right:
    width: 1440
    height: 1080
    K: [[3150.0, 0.0, 724.9], [0.0, 3150.0, 536.2], [0.0, 0.0, 1.0]]
    dist: [-0.06, 0.03, -0.0002, 0.0005, 0.0]
    R: [[-0.062378286, 0.998052578, 0.000000000], [0.055943038, 0.003496440, 0.998427840], [0.996483480, 0.062280217, -0.056052196]]
    t: [-0.000000000, 0.000000000, 0.321129257]
  render:                        # the twin's image formation (8-bit grey levels, DN)
    background_dn: 210.0
    vignetting: 0.12
    magnet_dn: 35.0
    read_noise_dn: 1.5
    shot_noise_gain_dn: 0.04
    blur_sigma_px: 0.7
    bubble_prob: 0.05            # per frame and view
    refraction_prob: 0.05
    noise_bank: 8
    artefact_on_magnet_prob: 0.1 # share of bubbles/smudges placed over the magnet (touch or merge)
    calibration_error_px: 0.3    # images formed by cameras this far (RMS px) from the tracker's calibration
    refraction:                  # planar air/water interface in front of the magnet (not in the tracker)
      enabled: null              # null: in water for every guidewire preset except air
      index: 1.333               # water, 20 C
      water_path_m: 0.02         # water in front of the holder origin along each camera's axis
  opencv:                        # type opencv: device indices or video/image-sequence paths
    left: 0
    right: 1
    background_left: null
    background_right: null
  basler:                        # type basler (pypylon, imported lazily): serials, "" = first found
    serial_left: ""
    serial_right: ""
    exposure_us: 1000.0
    timeout_ms: 1000

tracking:
  # Segmentation (background subtraction), PCA, triangulation and validity gates.
  threshold_dn: 40.0             # background - image >= this is foreground
  min_area_px: 80
  max_area_px: 40000
  min_elongation: 4.0            # ratio of the blob's principal standard deviations
  min_contrast_dn: 80.0          # mean darkening of a blob (rejects faint refraction smudges)
  border_margin_px: 2
  search_downsample: 4           # full-frame search on every 4th pixel/row (keep <= magnet width in px)
  use_roi: true                  # search around the last blob first, full frame when lost
  roi_margin_px: 48
  max_reprojection_px: 2.5
  length_tolerance: 0.35
  magnet_length_m: 0.009
  max_jump_m: 0.003              # allowed jump = max_jump_m + max_speed_m_s * dt
  max_speed_m_s: 0.2
  max_jump_deg: 15.0
  max_angular_speed_deg_s: 1500.0
  jump_reset_frames: 5
  continuity_timeout_s: 0.5
  distal_prior_h: [0.0, 0.0, 1.0]
  detect_frozen: true
  min_plane_angle_deg: 5.0

loop:
  rate_hz: 100.0                 # the control loop always runs at 100 Hz; pose may arrive at 15 Hz
  pose_source: images            # images (cameras -> tracker -> registration) | twin_pose (ideal, fast)
  backend: twin                  # the digital twin; hardware drivers register other backends
  reference_period_s: 1.3333333  # repetitive-control memory length for live attitude mode (0.75 Hz)

safety:
  deadman_ms: 250.0              # operator command older than this -> zero torque, advancer stop
  pose_loss_ms: 100.0            # no valid pose this long while driving -> latched fault, ramp to 0
  fault_ramp_a_per_s: 900.0      # ramp-down rate after a fault (45 A -> 0 in 50 ms)
  continuous_current_a: 35.0     # I2t reference: Navion_2_params.yaml max continuous current
  thermal_time_constant_s: 120.0 # first-order coil heating time constant
  thermal_derate_start: 0.85     # above this thermal state the current limit is derated
  overrun_window: 100            # periods
  overrun_fault_count: 10        # overruns within the window -> fault
  stall_fault_periods: 5.0       # a gap of this many periods between steps -> fault
  current_tracking_a: 6.0        # measured current this far from the command ...
  current_tracking_ms: 150.0     # ... for this long -> fault (stuck coil, lost commands)
  arm_delay_s: 1.0               # timing/amplifier checks armed this long after start (idle only)

sysid:
  # Multisine identification of torque -> tip angle (paper Sec. Identification, Fig. sysid_beta).
  dt_s: 0.01                     # the 100 Hz control period
  period_s: 10.0                 # 1000 samples per period, 0.1 Hz line spacing
  f_min_hz: 0.0                  # lines in (f_min_hz, f_max_hz]
  f_max_hz: 10.0
  line_spacing: 1                # every k-th DFT line
  amplitude_nm: 1.0e-8           # RMS torque: ~1.8 deg RMS in air (resonance-dominated), ~0.4 deg in water
  operating_point_nm: 0.0        # constant torque added to the multisine
  realisations: 10               # random-phase realisations
  periods: 10                    # periods applied per realisation
  transient_periods: 4           # dropped per realisation
  seed: 0
  axis: beta                     # beta (driven by tau_x) | alpha (driven by tau_y)

controllers:
  # Gains left null are designed from the identified plant of the run (control/controllers/design.py):
  # on the loop with the actuation delay, pose latency and rate, the ticks' hold and the delay-aware
  # filter, the largest k_p K with phase margin >= 45 deg and gain margin >= 6 dB (at 15 Hz pose:
  # what the slower pose allows), then the repetitive lead / Q-filter / gain for those gains.
  # `emns tune` prints the design; a number here (or in a trial spec) overrides the rule.
  plant: null                    # entry of `plants` to design from; null: the twin preset of the run
  plants:                        # G(s) = exp(-s T_d) K w0^2 / (s^2 + 2 D w0 s + w0^2), at 100 Hz pose
                                 # pose_latency_s: the cameras' (cameras.latency_s) within T_d
    air:    {K_rad_per_nm: 9.8e5, f0_hz: 4.8, damping: 0.035, delay_s: 0.048, pose_latency_s: 0.004,
             pose_rate_hz: 100.0, source: "paper Fig. sysid_beta (air)"}
    water:  {K_rad_per_nm: 8.3e5, f0_hz: 2.9, damping: 0.40, delay_s: 0.015, pose_latency_s: 0.004,
             pose_rate_hz: 100.0, source: "paper Fig. sysid_beta (water)"}
    # vessel: the paper states no fit; multisine on the realistic twin (alpha, 437 mm, 2e-7 N m RMS,
    # M = 6, 4 kept periods): K = 4.03e4 +- 26, f0 = 12.27 +- 0.03 Hz, D = 0.517 +- 0.001,
    # T_d = 13.4 +- 0.07 ms, median sigma_nl/sigma_n = 1.05
    vessel: {K_rad_per_nm: 4.03e4, f0_hz: 12.27, damping: 0.517, delay_s: 0.0134, pose_latency_s: 0.004,
             pose_rate_hz: 100.0, source: "identified on the twin (multisine, alpha, 437 mm)"}
  design:
    phase_margin_deg: 45.0
    gain_margin_db: 6.0
  manual:
    max_torque_nm: 1.0e-5        # operator torque command limit (radial), paper: up to 10 uN m
  attitude:                      # Eq. reduced_attitude_feedback: tau = -K_d w_B + k_p R (n x n_SP)
    kp_nm_per_rad: null          # null: designed from the plant
    kd_nms_per_rad: null
  integral:                      # integral action on the angle error (beyond the paper; docs/architecture.md §2)
    enabled: true                # applied while repetitive control is off (the two are not combined)
    ki_nm_per_rad_s: null        # null: designed with k_p for the static error to decay with time_constant_s
    time_constant_s: 1.0
  repetitive:                    # Sec. repetitive_control: u[(i-d) mod M] += gain * k_p * e[i]
    enabled: false               # the live console's start (a held set point: the integral settles it);
                                 # trial specs set their own (default on)
    gain: null                   # dimensionless (x k_p for torque, rad/rad for field alignment)
    lead_ms: null                # phase lead d*T_s (null: the closed loop's group delay)
    window: null                 # centred moving-average Q-filter, odd, wraparound
    learn_lag_ms: null           # learn the error this long before the tick on the filter's smoothed
                                 # estimate (0: its prediction; null: latency + one pose period)
  field_alignment:
    field_mt: 3.0                # prescribed |b|; matched torque gain k_p = |m| |b|

estimator:                       # delay-aware Kalman filter on (alpha, beta), re-propagation
  enabled: true
  # constant_velocity | constant_acceleration | second_order; null: chosen by the design rule
  model: null
  accel_noise_psd_rad2_per_s3: 20.0   # white angular acceleration (constant_velocity, second_order)
  jerk_noise_psd_rad2_per_s5: 3.0     # white angular jerk (constant_acceleration)
  measurement_noise_rad: 0.002   # tip-angle measurement noise (1 sigma)
  measurement_delay_ms: 15.0     # capture -> arrival, used when the pose carries no capture time
  history_s: 0.5                 # how far back a delayed measurement can still be fused
  initial_rate_std_rad_s: 1.0
  plant_static_gain_rad_per_nm: 8.3e5   # second_order only: the paper's water fit
  plant_natural_frequency_hz: 2.9
  plant_damping_ratio: 0.40

twin:
  # The digital twin (docs/architecture.md §3; control/twin/). Its true field model is independent of
  # magnetics.model_file (the controller's). Default: the model fitted to the real Navion
  # measurements, while the controller keeps the shipped 2020 calibration (A_b differs by ~13.5 %
  # at 437 mm, ~18 % at 549 mm), as the real field differs from the calibration the lab used.
  # config/overlays/ideal_twin.yaml sets the truth back to the controller's model.
  truth_model_file: navion/Navion_2_fit_dipole3.yaml
  substep_s: 0.001               # fixed physics substep
  history_s: 2.0                 # true-pose ring buffer (cameras render past capture times)
  field_cache_tol_m: 0.0005      # re-evaluate the per-ampere field when the magnet moved this far
  amplifier:
    # Closed current loop, -3 dB at 24.5 Hz for small signals (5 A, the paper); di/dt limited by
    # the bus voltage through the coil (L di/dt = v - R i), so the bandwidth drops above ~15 A
    # amplitude. order 1 (a PI loop on the coil): equivalent low-frequency delay 1/omega_c = 6.5 ms;
    # order 2 (Butterworth, damping 1/sqrt 2): 2 zeta / omega_n = 9.2 ms, which would leave the
    # camera ~1 ms of the identified T_d = 15 ms (water) (control/twin/amplifier.py).
    bandwidth_hz: 24.5
    order: 1
    damping_ratio: 0.7071067811865476   # order 2 only
    inductance_h: 0.15
    bus_voltage_v: 400.0
    output_limit_a: 45.0
    noise_rms_a: 0.02            # measurement noise of the current readback
    # error of the DELIVERED current that the readback does not show (the drive regulates its own,
    # offset, sensor): white noise per substep and a per-coil offset drawn once per seed, N(0, rms).
    # No figure in the paper: of the order of a servo drive's current-sensing error (0.1 % of 45 A).
    output_noise_rms_a: 0.01
    output_offset_rms_a: 0.05
    watchdog_ms: 50.0            # no command for longer -> setpoints ramp to 0
    watchdog_ramp_a_per_s: 200.0
    # Field gain saturation per coil: identity up to the knee, then knee + w tanh((|i|-knee)/w):
    # 45 A acts like 43.6 A (-3.1 %).
    saturation_knee_a: 40.0
    saturation_width_a: 4.5
    command_latency_s: null      # null: what the preset's T_d leaves (control/twin/delays.py)
  tip:
    # the TRUE lever arm from the centre of rotation (the pivot on the centreline) to the magnet
    # centre; the controller assumes tip.lever_m = 10 mm. 12 mm: the magnet's half-length plus the
    # free wire behind it (the paper: a characteristic, configuration-dependent constant). null: 10 mm.
    lever_m: 0.012
  guidewire:
    preset: vessel               # air | water | vessel (the live console: in the vessel phantom)
    # G(s) = exp(-s T_d) K w0^2 / (s^2 + 2 D w0 s + w0^2) (paper Fig. sysid_beta); the twin uses
    # k = 1/K, J = k / w0^2, c = 2 D w0 J and a rest direction rotated by rest_alpha/beta_deg
    # from the local centreline tangent.
    presets:
      air:    {K_rad_per_nm: 9.8e5, f0_hz: 4.8, damping: 0.035, delay_s: 0.048}
      water:  {K_rad_per_nm: 8.3e5, f0_hz: 2.9, damping: 0.40, delay_s: 0.015}
      # In the fluid-filled vascular model (paper Figs. allocation_limit, max_distance). The free
      # wire needs ~0.1 uN m for 5 deg; walls stiffen it 19x (K = 4.4e4, about the inertia in
      # water: f0 = 13 Hz) and hold it at beta = 2.3 deg. Chosen against the default truth (the
      # fitted field) with the controller on the shipped calibration: alpha = 5 deg sin(0.75 Hz)
      # at 437 mm and beta = 5.5 deg sin at 549 mm (about the holder axis) drive the controller's
      # pseudoinverse past 45 A in part of each cycle (4-7 % in the trials), while an exact
      # allocation needs at most 42.1 A of field (42.3 A of current through the saturation):
      # a margin of >= 5 % below 45 A (tests/control/twin/test_vessel_preset.py).
      # Contact mechanics (control/twin/physics.py; not in the paper, which gives no figure):
      # Coulomb friction mu = 0.02 of the restoring torque (the wall's normal load; the low end of
      # what coated guidewires show on silicone in water), breakaway 1.5x, a level drifting +-30 %
      # over ~0.5 s (non-repeatable), and the wall: the magnet touches it at
      # asin((r_vessel - r_magnet) / lever) from the centreline, there a 50x stiffer restoring torque.
      vessel: {K_rad_per_nm: 4.4e4, f0_hz: 13.0, damping: 0.5, delay_s: 0.015,
               rest_alpha_deg: 0.0, rest_beta_deg: 2.3,
               friction_coefficient: 0.02, friction_torque_nm: 0.0, stiction_ratio: 1.5,
               friction_variation: 0.3, friction_correlation_s: 0.5,
               wall_contact: true, wall_stiffness_ratio: 50.0}
  cameras:
    enabled: true
    rate_hz: null                # null: cameras.rate_hz
    latency_s: null              # null: cameras.latency_s (the rest of the preset's T_d is command transport)
    worker: null                 # render + track in a worker process; null: in real time yes, batch no
  mocap:
    markers_h_m: [[0.03, 0.02, -0.20], [-0.03, 0.025, -0.18], [0.0, -0.035, -0.16],
                  [0.025, -0.01, -0.12], [-0.02, 0.0, -0.14]]
    noise_m: 1.0e-4
  advancer:
    max_speed_mm_s: 10.0
    max_accel_mm_s2: 50.0
    initial_insertion_mm: 118.0  # pivot at (0, 0, -12) mm in H: the magnet (true lever 12 mm) at the holder origin
  vessel:
    tangent_window_mm: 3.0
    # Centreline tree in the holder frame (mm); each child starts at its parent's last point.
    branches:
      - {name: root, points_h_mm: [[0, 0, -130], [0, 0, 20]], radius_mm: 3.0}
      - {name: left, parent: root, points_h_mm: [[0, 0, 20], [6, -3, 35], [14, -6, 50], [20, -8, 62]], radius_mm: 2.5}
      - {name: right, parent: root, points_h_mm: [[0, 0, 20], [-6, 4, 35], [-13, 9, 50], [-18, 14, 62]], radius_mm: 2.5}
      - {name: left_a, parent: left, points_h_mm: [[20, -8, 62], [30, -8, 70], [40, -6, 75]], radius_mm: 2.0}
      - {name: left_b, parent: left, points_h_mm: [[20, -8, 62], [22, -16, 75], [24, -24, 85]], radius_mm: 2.0}
  faults:                        # active from the start; at run time: system.faults.set(...)
    camera_dropout: false
    camera_freeze: false
    pose_outlier_prob: 0.0
    pose_outlier_offset_m: 0.01
    amplifier_fault_coil: null
    stuck_coil: null
    command_loss: false
    loop_stall_s: 0.0
