# Reproduces Fig. max_distance: sinusoidal beta tracking (5.5 deg amplitude) at the largest
# demonstrated working distance, 549 mm from the coil cover, with an active 45 A constraint.
name: beta_549mm
environment: vessel
tip_distance_m: 0.549
controller: attitude
allocation: constrained
current_limit_a: 45
pose_rate_hz: 100
reference: {axis: beta, amplitude_deg: 5.5, offset_deg: 0.0, frequency_hz: 0.75}
repetitive: {enabled: true, gain: 1.0, lead_ms: 65, window: 17}   # paper: d T_s ~ 65 ms, N_q = 17
# Hand-set gains kept: here the rule does worse.  At 549 mm the 45 A limit is active for part of
# every cycle and takes torque away, so a k_p above the rule's (2.06e-5 at GM 6 dB on the
# identified plant) and a gentler learner track better: on the twin (twin pose, 40 s, true angle)
# 0.13 deg with these against 0.51 deg with the rule's k_p and learning gain.
gains: {kp_nm_per_rad: 2.3e-5}   # k_p K ≈ 1 on the 19x stiffer in-vessel wire
estimator_model: constant_acceleration   # predicts the sinusoid through the delay (stiff wire)
duration_s: 40
seed: 2
