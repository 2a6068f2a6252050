# Beyond the paper (issue #19): hold the tip in the vessel phantom at 437 mm while the twin's
# physiology moves it -- cardiac (72 bpm, harmonics) and respiratory (15 /min) motion of the
# vessel and the holder and the pulsatile flow torque on the tip, cerebral figures
# (control/twin/physiology.py), heart rate constant.  Repetitive control learns over the
# disturbance periods it ESTIMATES from the measured motion, cardiac and respiratory
# (control/controllers/adaptive_repetitive.py); `emns report` runs this spec with repetitive
# control off (feedback alone), with the cardiac learner only and with both.  90 s: the
# respiratory estimator locks after its 20 s window, the analysis takes the last 30 s.
name: physio_cerebral
environment: vessel
tip_distance_m: 0.437
controller: attitude
allocation: constrained
current_limit_a: 45
pose_source: twin_pose
reference: {axis: alpha, amplitude_deg: 0.0, offset_deg: 2.0, frequency_hz: 0.75}   # a held setpoint
repetitive: {enabled: true, period_source: estimated}
physiology: {enabled: true, hr_walk_bpm: 0.0}
duration_s: 90
seed: 1
