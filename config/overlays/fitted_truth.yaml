# Model mismatch: the twin's true field is the model fitted to the real Navion measurements
# (emns calibrate, sensor axes), the controller keeps allocating with the shipped 2020
# calibration. They differ by ~13.5 % (437 mm) and ~18 % (549 mm) in A_b, as the real hardware
# would differ from its calibration. This is the twin's default since the realism work; the
# overlay stays so that scripted runs which name it keep working.
twin:
  truth_model_file: navion/Navion_2_fit_dipole3.yaml
