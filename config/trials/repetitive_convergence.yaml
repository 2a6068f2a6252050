# Repetitive control (paper Sec. repetitive_control): the RMS tracking error of a periodic alpha
# reference per cycle as the phase-lead learning law with the N_q = 17 Q-filter converges.
name: repetitive_convergence
environment: water
tip_distance_m: 0.30
controller: attitude
allocation: constrained
current_limit_a: 45
pose_rate_hz: 100
reference: {axis: alpha, amplitude_deg: 5.0, offset_deg: 0.0, frequency_hz: 0.75}
repetitive: {enabled: true, gain: 0.5, lead_ms: 65, window: 17}
estimator_model: second_order   # the identified water plant driven by the commanded torque
duration_s: 20
seed: 4
