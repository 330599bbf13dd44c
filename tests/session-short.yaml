# Lockstep sessions of tests that need burns, not accuracy (the lockstep fault rig, the deterministic
# e2e, the sweep, the progress display): half the quick session's scan and sweep. Clamped seed 2 burnt
# 32/32 at 13 um mean with it. Not for real time (a starved machine drops frames from so short a scan)
# nor for a tracked phantom (it never came under the threshold): those use configs/session-quick.yaml.
calibration_scan:
  duration_s: 2.5
reconstruction_sweep:
  duration_s: 1.5
