# The heart rate climbs from 70 to 100 bpm over the trial (20 bpm/min): the period the
# repetitive law learns over moves by 30 %, beyond the 10 % after which its memory is resampled.
name: physio_tachycardia_ramp
environment: vessel
tip_distance_m: 0.437
controller: attitude
allocation: constrained
current_limit_a: 45
pose_source: twin_pose
reference: {axis: alpha, amplitude_deg: 0.0, offset_deg: 2.0, frequency_hz: 0.75}
repetitive: {enabled: true, period_source: estimated}
physiology: {enabled: true, heart_rate_bpm: 70.0, hr_ramp_bpm_per_min: 20.0, hr_walk_bpm: 0.0}
duration_s: 90
seed: 2
