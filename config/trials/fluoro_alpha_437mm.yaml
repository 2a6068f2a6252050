# Beyond the paper (issue #19 part 1): the alpha_437mm_15hz trial closed through the biplane
# fluoroscopy pose (control/fluoroscopy/) instead of the stereo cameras: 15 frames/s at the
# default dose, the gains designed for the fluoroscopy frame rate and latency.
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
duration_s: 20
seed: 1
