# The ideal rig: the realistic profile's parameters with every effect switched off, so the world is
# the software's own model (a rigid straight-chord probe, a plane, pinhole cameras, white ASAP noise,
# the 100 Hz loop of base.yaml). For unit tests and for comparison, never the default of a session.
extends: realistic
name: ideal
description: the ideal rig (every realism effect off)
sim:
  realism:
    bent_fibre: {enabled: false}
    asap_field_error: {enabled: false}
    asap_coloured_noise: {enabled: false}
    asap_latency: {enabled: false}
    stewart: {enabled: false}
    distortion: {enabled: false}
    defocus: {enabled: false}
    motion_blur: {enabled: false}
    frame_timing: {enabled: false}
    cockle: {enabled: false}
    laser: {enabled: false}
    looks: {enabled: false}
    burn_smear: {enabled: false}
    tool_flex: {enabled: false}
