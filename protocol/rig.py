"""What a real rig lets every process know before calibration (docs/conventions.md): the tool's
nominal tip offset in the platform frame, a straight probe of the nominal length. The software
starts from it and estimates the real one; the simulator's true, bent offset is not this."""
from __future__ import annotations

NOMINAL_TIP_OFFSET_MM = (0.0, 0.0, 54.0)
NOMINAL_L0_MM = NOMINAL_TIP_OFFSET_MM[2]
