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
