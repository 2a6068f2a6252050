# Open-loop manual torque step about beta (tau_x) on the free wire in water: the static gain K of
# Fig. sysid_beta appears as the settled angle / torque.
name: step_beta_manual
environment: water
tip_distance_m: 0.30
controller: manual
allocation: constrained
current_limit_a: 45
pose_rate_hz: 100
torque_profile: {shape: step, axis: beta, amplitude_nm: 5.0e-8, t0_s: 0.5}
duration_s: 4
seed: 5
