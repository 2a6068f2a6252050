# As physio_cerebral, with the breathing rate drifting: 15 +- 2 /min over 30 s (an assumption,
# no cited figure), the heart rate constant.  The respiratory estimator's 20 s window lags the
# breathing period by 10 s, a third of the variability's period; the respiratory learner's memory
# is therefore indexed by the breath's phase tracked sample by sample from the measured motion
# (control/controllers/phase_tracker.py; docs/physiology.md, "A phase reference per breath").
name: physio_breathing_drift
environment: vessel
tip_distance_m: 0.437
controller: attitude
allocation: constrained
current_limit_a: 45
pose_source: twin_pose
reference: {axis: alpha, amplitude_deg: 0.0, offset_deg: 2.0, frequency_hz: 0.75}
repetitive: {enabled: true, period_source: estimated}
physiology: {enabled: true, hr_walk_bpm: 0.0, rrv_amplitude_per_min: 2.0, rrv_period_s: 30.0}
duration_s: 90
seed: 1
