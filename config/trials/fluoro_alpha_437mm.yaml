# Beyond the paper (issue #19 part 1): the alpha_437mm_15hz trial closed through the biplane
# fluoroscopy pose (control/fluoroscopy/) instead of the stereo cameras, the same spec otherwise
# (40 s, seed 1): 15 frames/s at the default dose (30 nGy/frame), 60 ms from exposure to pose.
# The gains and the repetitive lead, window and learning gain are the rule's for that pose rate
# and latency, with the filter's measurement noise the reconstruction's measured accuracy at
# the dose (control.fluoroscopy.accuracy: 0.053 deg per axis at 30 nGy).  The stereo spec's
# hand-set lead 100 ms / window 17 diverge here (beta 3.8 deg true RMSE).
name: fluoro_alpha_437mm
environment: vessel
tip_distance_m: 0.437
controller: attitude
allocation: constrained
current_limit_a: 45
pose_rate_hz: 15
pose_source: fluoroscopy
reference: {axis: alpha, amplitude_deg: 5.0, offset_deg: 0.0, frequency_hz: 0.75}
repetitive: {enabled: true}   # gain, lead and window designed for the fluoroscopy delay
# The filter model is kept at constant acceleration: the rule, which ranks the kinematic models by
# k_p K alone, picks constant velocity here (k_p K 0.106 against 0.089), whose estimate is 13 %
# off the true angle over 0.1-0.75 Hz against 8.8 % (design.estimate_bias; repetitive control
# drives the estimate, not the true angle, to the reference) and whose designed learner diverges
# on the twin (40 s: beta 3.9 deg, alpha 0.91 deg true RMSE, against 0.06 / 0.55 deg).
estimator_model: constant_acceleration
duration_s: 40
seed: 1
