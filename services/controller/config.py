"""The controller's configuration: every key it reads, with its default and why."""
from __future__ import annotations

from protocol.rig import NOMINAL_TIP_OFFSET_MM

# Every key the controller reads, with its default. Values marked "assumption" have no published source.
DEFAULT_CONFIG: dict = {
    "kp": 0.2,  # eq. 13 gain per pose tick (1 kHz) on the in-plane beam error
    "kd": 0.0,  # eq. 13 gain on the per-tick change of that error
    "kz": 0.3,  # eq. 15 gain; 1.0 is the paper's, the incremental law rings above ~0.6 with a 100 Hz plant
    "pd_base": "goal",  # "goal" (incremental eq. 13+15), "tip" (paper-literal eq. 13) or "aim" (servo.AimServo:
                        # eq. 12 at target + a learnt correction, for a rate-limited plant; configs/controller.yaml)
    "ki_aim": 0.03,  # "aim": per-tick gain of the in-plane correction on the error the plant will not close
    "kz_aim": 0.02,  # "aim": per-tick gain of the depth trim along the probe
    "plant_tau_s": 0.005,  # "aim": the lag the servo's plant model follows its goal with (assumption)
    "plant_speed0_mm_s": 10.0,  # "aim": the model's tip speed until moves measure it
    "transit_mm": 0.1,  # "aim": a lead over this is a move (speed learnt on it, correction held)
    "d_lim_mm": 3.0,  # tip-to-surface distance held during treatment (assumption)
    "depth_tolerance_mm": 0.3,  # |d_tip - d_lim| allowed at firing (assumption)
    "threshold_um": 100.0,  # firing threshold when a Treat program gives none (paper: 20, 50, 100)
    "manual_rate_hz": 1.0,  # manual repetition rate when a Treat program gives none (paper: 0.5, 1.0)
    "vision_stale_after_s": 0.0668,  # two frame periods of 33.4 ms (interlock: vision_stale)
    "approach_eq12": False,  # a new target is first approached on eq. 12's fixed goal, without firing, and visual
    #                         servoing starts once the tip is within hold_reached_mm of it (or 0.5 s on) and a
    #                         frame exposed since has come in (servo.Approach; the paper's II: "the
    #                         corresponding goal position of the laser tip is sent to the Micron controller. During
    #                         the control, an error ... is minimized by visual servoing"; II.D: "the visual
    #                         servoing is slower than the control using a fixed goal position")
    "beam_visible_max_age_s": 0.1,  # servo on the beam only if a valid frame is this recent, else eq. 12
    "learn_burn_offset": True,  # aim the beam beside each target by what the burns so far showed: the burn
    #                            vision saw (VisionResult.burns) minus the beam estimate over its pulse, their
    #                            mean shrunk toward zero by one burn's weight (the treatment beam runs beside the
    #                            aiming beam by an amount nothing else measures; docs/fidelity.md)
    "burn_offset_max_mm": 0.15,  # a burn seen further than this from its pulse's beam is not taken (counted)
    "confirm_with_motion": True,  # a frame confirms a shot only if its measured error plus how far the poses say
    #                              the beam has moved since it is under the threshold (a beam that moved on since
    #                              the frame was seen is not where the frame saw it)
    "ask_period_s": 0.0334,  # a refused interlock ask is repeated (and counted) at most once a frame
    "laser_event_timeout_s": 0.5,  # no laser event this long after a fire: fault, program aborted
    "tracker_stale_after_s": 0.1,  # a tracker silent this long counts as unhealthy (3 frames)
    "max_goal_lead_mm": 1.0,  # anti-windup: the goal never runs further than this ahead of the tip
    "hold_reached_mm": 0.05,  # a Hold program is done once the tip is this close to its goal
    "kalman_q_mm2_per_s": 1e-4,  # bias random walk, (10 µm)²/s
    "kalman_r_mm2": 1e-4,  # vision beam noise, (10 µm)² per axis
    "kalman_p0_mm2": 1.0,  # initial bias variance, (1 mm)²: any calibration error is learnt from frames
    "kalman_velocity": False,  # add a bias velocity to the filter state
    "kalman_gate_chi2": 16.0,  # innovation gate (None: off)
    "kalman_gate_resets_after": 3,  # this many gated frames in a row re-initialise the bias
    "pose_history_s": 0.5,  # geometric predictions kept for late vision results
    "beam_estimate": "fused",  # "fused": geometry at the pose rate + a Kalman bias from vision (kalman.py);
    #                            "vision": the paper's Kalman filter on vision alone between frames
    "vision_kf_q_mm2_per_s3": 1.0,  # "vision": white-acceleration density of the spot's motion (assumption)
    "depth_axis": "goal",  # eq. 15's n_tool: "goal" (the candidate goal's axis through the RCM, so the depth
    #                        move leaves the beam put) or "target" (eq. 12's, RCM to target: the paper's)
    "offset_mm": NOMINAL_TIP_OFFSET_MM,  # until set_calibration
}

# What a treat program's `algorithm` (ControllerProgram.algorithm) changes in the configuration above.
# "micron" is the configuration as given; "paper" is the paper's section II.D as written: eq. 13 from the
# measured tip, eq. 15 at kz = 1 along eq. 12's n_tool, the beam from a Kalman filter on vision alone.
# Its gains are its own (the paper gives none; Pd is taken as 0): from the tip, kp is the fraction of the
# beam error put into the goal's lead, so the tip moves at ~2 pi f_loop kp e (5 /s with the Stewart
# platform's 40 Hz loop), and the vision-only estimate is 20-50 ms late: in the toy loop (100 Hz plant)
# kp 0.03-0.05 oscillated and burnt nothing, 0.01-0.02 burnt every target (docs/paper-baseline.md).
# controller.yaml's `algorithms:` may add to or change these.
ALGORITHMS: dict[str, dict] = {
    "micron": {},
    "paper": {"pd_base": "tip", "kz": 1.0, "kp": 0.02, "kd": 0.0, "beam_estimate": "vision", "learn_burn_offset": False, "confirm_with_motion": False,
              "depth_axis": "target", "vision_kf_q_mm2_per_s3": 1.0, "approach_eq12": True},
}


def checked_config(config: dict | None) -> dict:
    """DEFAULT_CONFIG with `config` over it; an unknown key or a bad choice fails here."""
    cfg = dict(DEFAULT_CONFIG)
    for k, v in (config or {}).items():
        if k not in DEFAULT_CONFIG:
            raise ValueError(f"unknown controller config key {k!r}; known: {sorted(DEFAULT_CONFIG)}")
        cfg[k] = v
    if cfg["pd_base"] not in ("aim", "goal", "tip"):
        raise ValueError(f"pd_base must be 'aim', 'goal' or 'tip', not {cfg['pd_base']!r}")
    if cfg["depth_axis"] not in ("goal", "target"):
        raise ValueError(f"depth_axis must be 'goal' or 'target', not {cfg['depth_axis']!r}")
    return cfg
