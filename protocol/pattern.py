"""The paper's treatment pattern (section III.A, FIGURES.md): 32 targets on circles of 1, 2 and 3 mm
diameter, 600 µm apart. The planner builds its rings from it (orchestrator/patterns.py) and scoring
draws its circles on the post-operative image (services/scoring/image.py): one pattern, known to both."""
from __future__ import annotations

PAPER_RING_DIAMETERS_MM = (1.0, 2.0, 3.0)
PAPER_SPACING_MM = 0.6
PAPER_TARGET_COUNT = 32
