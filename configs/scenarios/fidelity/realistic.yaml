# The realistic rig: what a real Micron, ASAP and stereomicroscope would do and would NOT tell the
# software. Merged over a scenario's `sim:` section (`--fidelity realistic`, the sessions' default).
# Every effect has its own `enabled` switch: `--fidelity realistic-<effect>[-<effect>...]` turns
# those off (docs/fidelity.md's error budget is one loop over them). Only hardware_sim reads this
# file (tests/foundation/test_fidelity_isolation.py). Each value: its source, or "assumption" with
# the range thought plausible.
name: realistic
description: the realistic rig (hidden geometry, 6-DOF motors, latency, optics)
sim:
  realism:
    bent_fibre:                 # the beam leaves along the fibre's distal tangent, not the chord
      enabled: true
      arc_ratio: 1.0            # tangent's angle from the chord / chord's angle from the mount axis;
                                # 1.0 = a uniform arc (geometry), with the paper's 0.12/0.73 deg chord
                                # (FIGURES); assumption, range 0 (kink at the mount) to 2 (bend near the tip)
    asap_field_error:           # smooth systematic position error over the tracker's workspace
      enabled: true
      amplitude_um: 15.0        # assumption: no published ASAP accuracy map; a few times its < 10 um
                                # RMS noise (FIGURES), range 5-40 um
      wavelength_mm: 30.0       # assumption: smooth over the 27 cm^3 (30 mm) workspace, range 15-60 mm
    asap_coloured_noise:        # the noise is low-pass (AR(1)), same RMS as base.yaml's white noise
      enabled: true
      corr_time_s: 0.005        # assumption: LED-centroid noise correlated over a few samples, 1-20 ms
    asap_latency:               # a pose describes the platform this long before its stamp
      enabled: true
      latency_ms: 2.0           # assumption: 1 kHz sampling plus the tracker's processing, 1-3 ms
    stewart:                    # 6-DOF Gough-Stewart platform, six SQUIGGLE SQL-RV-1.8 linear motors
      enabled: true             # (paper II.A); replaces base.yaml's 100 Hz loop on the 6-vector
      base_radius_mm: 9.0       # assumption: handle-side joint circle (a ~25 mm handle), 6-12 mm
      platform_radius_mm: 5.0   # assumption: tool-mount joint circle, 3-7 mm
      base_spread_deg: 20.0     # assumption: angle between a joint pair on the handle, 10-30 deg
      platform_spread_deg: 100.0  # assumption: the mount's pairs, offset 60 deg (classic 6-6 layout)
      joint_height_mm: 18.0          # assumption: joint-plane separation at neutral, 12-25 mm
      stroke_mm: 10.0           # assumption: +-5 mm of leg travel (6-12); the calibration scan's 10 deg tilts
                                # about a tip 17 mm below the RCM need ~+-4 mm
      max_speed_mm_s: 15.0      # assumption, 10-20 mm/s (New Scale: SQUIGGLE "speed varies with applied
                                # load and device friction"); with the next two, the least that holds
                                # the tip to ~23 um RMS under base.yaml's tremor (a fixed goal,
                                # python /tmp-free check in tests/hardware_sim/test_realism.py), near
                                # FIGURES' handheld under-25-um tracking (Yang 2015); 5 mm/s: 155 um
      max_accel_mm_s2: 2000.0   # assumption, 1000-4000 mm/s^2 (400: 124 um RMS under tremor)
      loop_bandwidth_hz: 40.0   # assumption: each motor's encoder loop, 25-60 Hz (30 Hz: 32 um RMS;
                                # FIGURES' 84-123 Hz is the older 3-DOF piezo Micron's)
      deadband_um: 1.0          # assumption: encoder resolution ~0.5 um, deadband 0.5-2 um
      breakaway_speed_mm_s: 0.05  # assumption (stick-slip): from rest, a commanded speed under this
                                # does not move the motor; 0.02-0.2 mm/s
    distortion:                 # stereomicroscope + camera adapter lens distortion (OpenCV model)
      enabled: true
      corner_shift_px: [-4.0, -3.2]  # assumption: barrel, 0.5-1 % of the 500 px half-diagonal
      tangential_px: [0.8, -0.6]     # assumption: decentring, under 1 px
    defocus:                    # depth of field: the probe blurs with its height above the focal plane
      enabled: true
      blur_px_per_mm: 1.5       # assumption: Gaussian sigma per mm outside the depth of field, 0.5-3
      depth_of_field_mm: 1.0    # assumption: OPMI at ~10x, 0.5-2 mm
    motion_blur:                # the aiming beam integrated over the exposure (base.yaml exposure_s)
      enabled: true
      samples: 4                # sub-exposure positions averaged (a rendering choice, not a parameter)
    frame_timing:
      enabled: true
      content_lag_ms: 8.0       # assumption: a frame shows the scene this long before its stamp
                                # (mid-exposure to the stamped trigger, 0-15 ms)
      drop_probability: 0.01    # assumption: a trigger the cameras miss, 0.1-2 %
      late_probability: 0.02    # assumption: a frame handed over late (USB / driver hiccup), 0.5-5 %
      late_max_ms: 30.0         # assumption: by 1 ms to this (uniform), 10-30; under the 33 ms frame period,
                                # so frames still arrive in order
    cockle:                     # the paper slide is not flat (issue: "tens of um off a plane")
      enabled: true
      amplitude_um: 25.0        # assumption: 10-50 um
      wavelength_mm: [4.0, 7.0] # assumption: wavelengths of the two cockle waves, 3-10 mm
    laser:
      enabled: true
      treatment_offset_um: 25.0 # assumption: treatment beam off the aiming beam at the surface, 0-50 um
      trigger_latency_ms: 3.0   # assumption: controller output to the laser's emission, 1-5 ms
      spot_size_cv: 0.10        # assumption: burn diameter varies 10 % (1 sigma), 5-20 %
      spot_ellipticity: 0.10    # assumption: burns 10 % longer one way, random axis, 0-20 %
    looks:                      # what the cameras see of the probe and the beam
      enabled: true
      # glare and glow are at the low end of their ranges, in the software's favour: at glare 0.2 the
      # tip detector is biased ~6.6 px along the shaft, at glow 0.35 the beam detector reports
      # "ambiguous" on every frame (measured on hardware_sim.simdata scans); docs/fidelity.md
      glare_gain: 0.1           # assumption: extra specular glare on the shaft, 0-1
      fibre_glow: 0.1           # assumption: the fibre end glows with the aiming beam, 0-1
      bevel_deg: 80.0           # assumption: an endoprobe's end face is near square, 70-90 deg
      speckle_contrast: 0.25    # assumption: aiming-beam speckle on paper, 0.1-0.5
      halo_fraction: 0.15       # assumption: scattered light in a halo, 0.05-0.3 of the core's power
      halo_sigma_factor: 3.0    # assumption: the halo's width in core sigmas, 2-5
    burn_smear:                 # the beam moves during the 20 ms pulse (paper: 3.0 W, 20 ms): the burn is
      enabled: true             # the union of the spots along its path, its centre the path's mean;
                                # no parameter of its own (the pulse is base.yaml's, the path the world's)
    tool_flex:                  # the probe bends as a cantilever from its mount under its weight and the
      enabled: true             # mount's acceleration (the hand's and the platform's motion); tool.py ToolFlex
      flexural_rigidity_n_mm2: 111.0   # a 29 G stainless tube (base.yaml's probe; 0.337 / 0.184 mm, E 193 GPa):
                                # E*I = 111 N mm^2; assumption 100-1000 (a stepped endoprobe is stiffer)
      linear_density_g_per_mm: 0.00055 # the tube (0.0626 mm^2 of steel, 7.9 g/cm^3) and its fibre; assumption
                                # 0.0004-0.001. Sags 52 um held level, 22 um at base.yaml's 25 deg tilt
      load_cutoff_hz: 83.0      # the first bending mode of that cantilever, 54 mm long (3.516/2pi sqrt(EI/rho L^4));
                                # the quasi-static bend cannot follow faster loads
