"""Verbs beyond the launcher's: each registers its parser here and calls its core."""
from __future__ import annotations

from hardware_sim import verbs as sim_verbs
from orchestrator import bench_cli, calibrate_cli, runs_cli, session_cli
from services.export import verbs as export_verbs
from services.monitor import verbs as monitor_verbs
from services.recorder import verbs as recorder_verbs
from services.vision import verbs as vision_verbs

REGISTER: list = [session_cli.register, calibrate_cli.register, bench_cli.register, runs_cli.register, sim_verbs.register, recorder_verbs.register,
                  vision_verbs.register, export_verbs.register, monitor_verbs.register]
