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
repetitive: {enabled: true, gain: 1.0, lead_ms: 65, window: 17}
gains: {kp_nm_per_rad: 2.3e-5}   # k_p K ≈ 1 on the 19x stiffer in-vessel wire
estimator_model: constant_acceleration   # predicts the sinusoid through the delay (stiff wire)
duration_s: 40
seed: 2
