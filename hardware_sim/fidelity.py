"""The names of the simulated rig's fidelity profiles and realism effects (names only, no parameters).

The CLI validates `--fidelity` and `--without` with these; the parameters themselves stay in
configs/scenarios/fidelity/ and hardware_sim.params, which no service reads.
"""
from __future__ import annotations

FIDELITIES = ("realistic", "ideal")
EFFECTS = ("bent_fibre", "asap_field_error", "asap_coloured_noise", "asap_latency", "stewart", "distortion",
           "defocus", "motion_blur", "frame_timing", "cockle", "laser", "looks", "burn_smear",
           "tool_flex")


def parse_fidelity(spec: str) -> tuple[str, tuple[str, ...]]:
    """`realistic`, `ideal`, or a profile with effects switched off: `realistic-bent_fibre-stewart`."""
    name, *off = str(spec).split("-")
    if name not in FIDELITIES:
        raise ValueError(f"fidelity {spec!r}: the profile is one of {', '.join(FIDELITIES)}")
    unknown = [e for e in off if e not in EFFECTS]
    if unknown:
        raise ValueError(f"fidelity {spec!r}: unknown effect(s) {unknown}; effects: {', '.join(EFFECTS)}")
    return name, tuple(off)
