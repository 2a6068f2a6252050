# The ideal twin: the truth is what the controller assumes -- its own field model (the shipped
# 2020 calibration), its lever arm, no friction or wall, no error on the delivered current. What
# is left: the amplifier dynamics, the field gain saturation above 40 A and the delays. The report
# runs the paper's trials under the default (realistic) twin and under this overlay, side by side.
twin:
  truth_model_file: navion/Navion_2_Calibration_24-02-2020.yaml
  tip: {lever_m: null}
  amplifier: {output_noise_rms_a: 0.0, output_offset_rms_a: 0.0}
  advancer: {initial_insertion_mm: 120.0}
  guidewire:
    presets:
      vessel: {K_rad_per_nm: 4.4e4, f0_hz: 13.0, damping: 0.5, delay_s: 0.015,
               rest_alpha_deg: 0.0, rest_beta_deg: 2.3, friction_coefficient: 0.0, friction_variation: 0.0,
               stiction_ratio: 1.0, wall_contact: false}
