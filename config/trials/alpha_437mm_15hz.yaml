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
# k_p, k_d, the estimator model and the learning gain are the rule's for the 15 Hz loop
# (control/controllers/multirate.py: k_p 8.4e-6, k_p K = 0.34, GM 6 dB, constant acceleration).
# Kept: the paper's N_q = 17, and its 65 ms lead plus about half a 15 Hz frame (100 ms): on the
# twin (twin pose, 40 s, true angle) 0.211 deg with it, 0.219 with the rule's 20 ms lead, 0.205 with
# the former hand-set k_p 1.1e-5 / gain 2.0.
repetitive: {enabled: true, lead_ms: 100, window: 17}
# integral action off (TrialSpec default here): the paper's P(D) law; with it 0.247 deg against 0.224
duration_s: 40
seed: 1
