# The controller's configuration: one set for every scenario (never tuned per setting).
# Keys are services.controller.core.DEFAULT_CONFIG's; anything not given keeps its default there.
controller:
  # The servo law (the "micron" algorithm's; "paper" sets its own): the aim point, services/controller/
  # servo.py AimServo. Eq. 12 at the target shifted by a correction learnt from the beam error against a
  # model of the manipulator following the goal (lag plant_tau_s, its speed measured on the moves), so a
  # new target is a step the motors make at their own speed, not an integrator outrunning them. The
  # incremental eq. 13+15 (pd_base goal, kp 0.2 per 1 kHz tick) was set on the ideal rig's 100 Hz linear
  # loop; on the realistic rig's Stewart platform (speed/acceleration-limited legs) it limit-cycles.
  pd_base: aim
  ki_aim: 0.03               # per 1 kHz tick; measured: 0.2 limit-cycles on the Stewart platform, 0.01-0.1 work
  kz_aim: 0.02               # per tick, the depth trim (assumption: the in-plane gain's order)
  plant_tau_s: 0.005         # assumption: between the ideal loop's ~2 ms and the platform's ~10 ms
  kalman_r_mm2: 1.0e-3       # one frame's beam noise per axis, (32 um)^2, for both algorithms' filters:
                             # measured on the realistic rig as the frame-to-frame sd / sqrt(2) of vision
                             # minus geometry in treatment (clamped seed 1: 26 um, handheld seed 1: 34 um;
                             # white, lag-1 autocorrelation 0.24 / -0.09). At the default (10 um)^2 the
                             # fused filter's gate refused 27 of 83 and 32 of 93 of those frames.
  d_lim_mm: 3.0              # tip-to-surface distance along the probe (assumption; paper gives no value)
  depth_tolerance_mm: 0.3    # |d_tip - d_lim| allowed at firing (assumption)
node:
  vision_latency_ms: 20.0    # modelled vision latency in accelerated mode: < one frame (paper: "all image
                             # processing ... completed before new images are captured"); assumption
  state_every_ticks: 20      # ControllerState at 50 Hz of device time
  wait_warn_s: 30.0          # log when a lockstep wait lasts this long
  result_timeout_s: 20.0     # wall seconds a lockstep tick waits for a vision/tracker result before it
                             # counts the frame as missing (a crashed process must not stall the run)
