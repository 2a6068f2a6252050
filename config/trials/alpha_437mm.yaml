# Reproduces Fig. allocation_limit (100 Hz): sinusoidal alpha tracking in the vessel phantom with
# the magnet 437 mm from the coil cover and 45 A limits; the pseudoinverse violates 45 A in part
# of each cycle and constrained allocation redistributes the currents through the nullspace.
name: alpha_437mm
environment: vessel
tip_distance_m: 0.437
controller: attitude
allocation: constrained
current_limit_a: 45
pose_rate_hz: 100
reference: {axis: alpha, amplitude_deg: 5.0, offset_deg: 0.0, frequency_hz: 0.75}
repetitive: {enabled: true, lead_ms: 65, window: 17}   # paper: d T_s ~ 65 ms, N_q = 17; gain from the plant (control/controllers/design.py)
# integral action off (the TrialSpec default for a reference the repetitive law learns): the paper's
# P(D) law; with it the true RMSE was 0.209 deg against 0.120 (docs/architecture.md §2)
duration_s: 40
seed: 1
