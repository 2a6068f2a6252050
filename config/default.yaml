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
