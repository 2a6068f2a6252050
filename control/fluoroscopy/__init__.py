"""Biplane fluoroscopy pose feedback (the paper's outlook: X-ray pose at clinical frame rates).

``config`` (the C-arm views, dose, frame rate), ``geometry`` (cone-beam projection as a pinhole
camera in the C-arm frame), ``render`` (attenuation projections with quantum noise),
``reconstruct`` (magnet segmentation, two-view axis reconstruction, fiducial registration to W)
and ``source`` (the pose source the loop polls).  docs/architecture.md §3.
"""
