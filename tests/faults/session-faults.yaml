# The fault rigs' sessions: the shortest calibration that still burns (a fault test needs burns, not
# accuracy). Half the quick session's scan and sweep: the offset to ~100 um, inside the device's
# threshold + margin.
calibration_scan:
  duration_s: 2.5
reconstruction_sweep:
  duration_s: 1.5
