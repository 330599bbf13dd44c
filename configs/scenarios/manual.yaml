# Handheld manual (unaided) trials: the simulated person moves the handle to bring the aiming beam
# onto each shown target while the controller fires at a fixed rate (paper, III.B). Table I columns
# 4-5. The manipulator is locked for the treatment by the controller (manual mode disables the
# servo: neutral pose), not by the hardware: the calibration scan and the sweep still need it.
extends: base
name: manual
description: unaided trials; a simulated operator aims the beam, the manipulator locked while the laser fires at a fixed rate (paper III.B)
sim:
  manipulator:
    locked: false               # switch: the controller's manual mode locks the servo for the treatment
  hand:
    drift:
      enabled: false            # switch: the operator's own reaches are the voluntary motion (assumption)
  operator:
    enabled: true               # switch: the simulated person of the unaided trials
