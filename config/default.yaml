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
  manual:
    max_torque_nm: 1.0e-5        # operator torque command limit (radial), paper: up to 10 uN m
  attitude:                      # Eq. reduced_attitude_feedback: tau = -K_d w_B + k_p R (n x n_SP)
    kp_nm_per_rad: 1.65e-6       # = |m| * 3 mT (matched to the field-alignment benchmark);
                                 # free wire in water: loop gain k_p K = 1.4, gain margin 2.2
    kd_nms_per_rad: 0.0          # 0 in water (paper); in air damp through the estimator
  repetitive:                    # Sec. repetitive_control: u[(i-d) mod M] += gain * k_p * e[i]
    enabled: true
    gain: 0.5                    # dimensionless (x k_p for torque, rad/rad for field alignment)
    lead_ms: 65.0                # phase lead d*T_s
    window: 17                   # centred moving-average Q-filter, odd, wraparound
  field_alignment:
    field_mt: 3.0                # prescribed |b|; matched torque gain k_p = |m| |b|

estimator:                       # delay-aware Kalman filter on (alpha, beta), re-propagation
  enabled: true
  model: constant_acceleration   # constant_velocity | constant_acceleration | second_order
  accel_noise_psd_rad2_per_s3: 20.0   # white angular acceleration (constant_velocity, second_order)
  jerk_noise_psd_rad2_per_s5: 3.0     # white angular jerk (constant_acceleration)
  measurement_noise_rad: 0.002   # tip-angle measurement noise (1 sigma)
  measurement_delay_ms: 15.0     # capture -> arrival, used when the pose carries no capture time
  history_s: 0.5                 # how far back a delayed measurement can still be fused
  initial_rate_std_rad_s: 1.0
  plant_static_gain_rad_per_nm: 8.3e5   # second_order only: the paper's water fit
  plant_natural_frequency_hz: 2.9
  plant_damping_ratio: 0.40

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

cameras:
  # Stereo tip tracking cameras (paper Sec. Tracking): driver type twin | opencv | basler.
  # Calibrations: OpenCV convention, holder -> camera (x_cam = R x_H + t, metres). The shipped
  # ones are the twin's: two roughly orthogonal views, 0.30/0.32 m from the holder origin.
  type: twin
  rate_hz: 100.0                 # 100 Hz, or 15 Hz (clinical fluoroscopy rate)
  latency_s: 0.015               # capture (mid-exposure) -> frame delivered to the tracker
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
