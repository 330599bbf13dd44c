# How the orchestrator runs a session: one set for every scenario (never tuned per setting).
rcm_above_tip_mm: 17.0        # RCM on the probe axis this far above the neutral tip (slide: a virtual RCM,
                              # ~20 mm above the surface; assumption)
d_lim_mm: 3.0                 # tip-to-surface distance along the probe during treatment (assumption)
calibration_scan:             # orchestrator.motion.calibration_scan arguments
  duration_s: 15.0           # ~450 frame pairs: the offset error falls as 1/sqrt(samples)
  tilt_deg: 10.0             # tilting about the tool's own axes makes the offset observable
  lateral_mm: 1.5
  heights_mm: [1.2, 4.0]     # above the nominal surface; the workspace reaches about 1.0-4.4 mm
reconstruction_sweep:         # orchestrator.motion.reconstruction_sweep arguments
  duration_s: 4.0
  area_diameter_mm: 3.6
zones:                        # avoidance disks in surface mm around the pattern centre (the fovea)
  - {name: fovea, center_uv_mm: [2.6, 0.0], radius_mm: 0.5}
treat_timeout_s: 240.0        # device seconds a treatment may take before the session aborts
scoring_timeout_s: 60.0       # wall seconds to wait for the scoring service's verdict
scenarios:                    # how each simulator scenario is treated
  clamped: {mode: automated, tracking: false}
  handheld: {mode: automated, tracking: false}
  manual: {mode: manual, tracking: false}
  phantom: {mode: automated, tracking: true}
device_check:                 # the device's own aim check of each shot (DevicePlan.tolerance_um)
  margin_um: 100.0            # added to the threshold: the device's beam is geometry alone (ASAP pose and the
                              # calibrated offset), without vision's correction the controller fires on (assumption)
  manual_um: 500.0            # manual trials fire where the operator aims: about 2x the paper's worst manual
                              # error (265 um, Table I) (assumption)
