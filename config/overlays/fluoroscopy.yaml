# Pose feedback from biplane fluoroscopy (the paper's outlook): two simulated X-ray views of the twin
# at 15 frames/s, 60 ms from exposure to pose (control/fluoroscopy/). A fluoroscopy pose is up to
# 1/15 s + 60 ms = 127 ms old just before the next one arrives, so the pose-loss limit is one missed
# frame beyond that (127 + 67 ms, rounded up): a lost frame is tolerated, two are a pose loss.
loop:
  pose_source: fluoroscopy
safety:
  pose_loss_ms: 200
