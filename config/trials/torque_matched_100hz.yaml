# Reproduces Fig. fa_vs_torque_summary_075hz (torque half, 100 Hz): torque-based allocation at the
# magnetic stiffness of the 3 mT field-alignment run, k_p = |m| ||b||, same reference and position.
name: torque_matched_100hz
environment: water
tip_distance_m: 0.30
controller: attitude
allocation: constrained
current_limit_a: 45
pose_rate_hz: 100
reference: {axis: alpha, amplitude_deg: 5.0, offset_deg: 0.0, frequency_hz: 0.75}
repetitive: {enabled: true, gain: 0.3, lead_ms: 65, window: 17}
gains: {kp_match_field_mt: 3.0}
# Kept: k_p is the matched stiffness of the field-alignment run (the paper's comparison), which
# the rule does not choose, and the estimator model and learning gain stay the ones chosen for it:
# the rule's model, designed for its own k_p, gives 0.237 deg true RMSE against 0.235 here
# (twin pose, 40 s).
estimator_model: second_order   # the identified water plant driven by the commanded torque (delay-aware KF)
duration_s: 40
seed: 3
