# Reproduces Fig. fa_vs_torque_summary_075hz (field-alignment half, 100 Hz): conventional field
# alignment with a prescribed 3 mT field, i = A_b(p)^+ b_SP, with a learned field-direction
# correction; compare with torque_matched_100hz.yaml (same reference and position).
name: fa_3mt_100hz
environment: water
tip_distance_m: 0.30
controller: field_alignment
allocation: constrained
current_limit_a: 45
pose_rate_hz: 100
reference: {axis: alpha, amplitude_deg: 5.0, offset_deg: 0.0, frequency_hz: 0.75}
# Kept: the learner corrects the field direction here (rad/rad); the gain rule designs the
# torque-mode learner only (control/controllers/design.py), so the gain stays set.
repetitive: {enabled: true, gain: 0.3, lead_ms: 65, window: 17}
field_alignment: {field_mt: 3.0}
duration_s: 40
seed: 3
