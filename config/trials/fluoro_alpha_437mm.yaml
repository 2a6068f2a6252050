# Beyond the paper (issue #19 part 1): the alpha_437mm_15hz trial closed through the biplane
# fluoroscopy pose (control/fluoroscopy/) instead of the stereo cameras, the same spec otherwise
# (40 s, seed 1): 15 frames/s at the default dose (30 nGy/frame), 60 ms from exposure to pose.
# The gains and the repetitive lead, window and learning gain are the rule's for that pose rate
# and latency, with the filter's measurement noise the reconstruction's measured accuracy at
# the dose (control.fluoroscopy.accuracy: 0.053 deg per axis at 30 nGy).  With the stereo spec's
# hand-set lead 100 ms / window 17 instead of the rule's (10 ms, 25): alpha 0.481 deg, not 0.546;
# kept designed: no spec hand-sets gains for the fluoroscopy delay (the 100 ms is the paper's 65 ms
# plus half a camera frame).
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
# The filter model too is the rule's, from constant acceleration and second order
# (control.controllers.resolve.FLUOROSCOPY_MODELS: constant velocity's learner diverges here).
duration_s: 40
seed: 1
