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
# Gains, learning gain and estimator model are the rule's (water, 100 Hz: k_p 1.98e-6, k_d
# 7.9e-8, constant velocity); the paper's lead (d T_s ~ 65 ms) and N_q = 17 are kept.  On the twin
# (twin pose, 20 s, true angle) 0.070 deg against 0.152 with the former gain 0.5 / second_order.
repetitive: {enabled: true, lead_ms: 65, window: 17}
# integral action off (as under every learner): the paper's P(D) law; with both on, 0.066 deg
# against 0.077 here, but the combination fails elsewhere (docs/architecture.md §2)
duration_s: 20
seed: 4
