# Reproduces Fig. allocation_limit (15 Hz pose feedback, the clinical fluoroscopy rate): sinusoidal alpha tracking in the vessel phantom with
# the magnet 437 mm from the coil cover and 45 A limits; the pseudoinverse violates 45 A in part
# of each cycle and constrained allocation redistributes the currents through the nullspace.
name: alpha_437mm_15hz
environment: vessel
tip_distance_m: 0.437
controller: attitude
allocation: constrained
current_limit_a: 45
pose_rate_hz: 15
reference: {axis: alpha, amplitude_deg: 5.0, offset_deg: 0.0, frequency_hz: 0.75}
# k_p, k_d, the estimator model and the learner are the rule's for the 15 Hz loop
# (control/controllers/multirate.py: k_p 8.4e-6, k_p K = 0.34, GM 6 dB, constant acceleration).
# The learner learns the error 80 ms before the tick on the filter's smoothed estimate
# (control/controllers/design.py learning_lag_s; docs/fluoroscopy.md "The learner on the smoothed
# estimate"): the rule's lead 10 ms, N_q 7, g 2.43 give 0.125 deg true; the former hand-set
# 100 ms / 17 (the paper's 65 ms plus half a frame, tuned for the learner on the prediction) 0.188
# on it, 0.232 on the prediction.
repetitive: {enabled: true}
# integral action off (TrialSpec default here): the paper's P(D) law; with it 0.247 deg against 0.224
duration_s: 40
seed: 1
