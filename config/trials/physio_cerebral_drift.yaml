# As physio_cerebral, with the heart rate drifting: a slow random walk (sigma 3 bpm over 30 s,
# the default) and a sinusoidal variability of +-4 bpm over 12 s, so the disturbance is not
# periodic; the estimator re-locks as the period moves.
name: physio_cerebral_drift
environment: vessel
tip_distance_m: 0.437
controller: attitude
allocation: constrained
current_limit_a: 45
pose_source: twin_pose
reference: {axis: alpha, amplitude_deg: 0.0, offset_deg: 2.0, frequency_hz: 0.75}
repetitive: {enabled: true, period_source: estimated}
physiology: {enabled: true, hrv_amplitude_bpm: 4.0, hrv_period_s: 12.0}
duration_s: 90
seed: 1
