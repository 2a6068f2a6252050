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
repetitive: {enabled: true, gain: 1.0, lead_ms: 65, window: 17}
gains: {kp_nm_per_rad: 2.3e-5}   # k_p K ≈ 1 on the 19x stiffer in-vessel wire
estimator_model: constant_acceleration   # predicts the sinusoid through the delay (stiff wire)
duration_s: 40
seed: 1
