# Sessions of tests that need burns, not accuracy (the fault rigs, the deterministic e2e, the sweep): half
# the quick session's scan and sweep. Clamped seed 2 burnt 32/32 at 13 um mean with it; a tracked
# phantom did not come under the threshold (its tests use configs/session-quick.yaml).
calibration_scan:
  duration_s: 2.5
reconstruction_sweep:
  duration_s: 1.5
