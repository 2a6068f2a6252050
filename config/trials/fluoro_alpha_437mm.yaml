# Beyond the paper (issue #19 part 1): the alpha_437mm_15hz trial closed through the biplane
# fluoroscopy pose (control/fluoroscopy/) instead of the stereo cameras, the same spec otherwise
# (40 s, seed 1): 15 frames/s at the default dose (30 nGy/frame), 60 ms from exposure to pose.
# The gains and the repetitive learner are the rule's for that pose rate and latency, with the
# filter's measurement noise the reconstruction's measured accuracy at the dose
# (control.fluoroscopy.accuracy: 0.053 deg per axis at 30 nGy).  The learner learns the error
# 130 ms (latency + one frame) before the tick on the filter's smoothed estimate, its lead 20 ms,
# N_q 5 and gain 7.94 designed on the loop that closes (docs/fluoroscopy.md): alpha 0.085 deg true,
# against 0.546 with the learner on the 60 ms prediction (the rule's 10 ms / 25 then).
name: fluoro_alpha_437mm
environment: vessel
tip_distance_m: 0.437
controller: attitude
allocation: constrained
current_limit_a: 45
pose_rate_hz: 15
pose_source: fluoroscopy
reference: {axis: alpha, amplitude_deg: 5.0, offset_deg: 0.0, frequency_hz: 0.75}
repetitive: {enabled: true}   # gain, lead, window and lag designed for the fluoroscopy delay
# The filter model too is the rule's, from constant acceleration and second order
# (control.controllers.resolve.FLUOROSCOPY_MODELS: constant velocity's learner diverges here).
duration_s: 40
seed: 1
