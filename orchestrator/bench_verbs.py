"""`micron bench` verbs beyond table1: profile, latency, sweep (each in its own module)."""
from __future__ import annotations


def register(verbs) -> None:
    from orchestrator import latency, profile_cli, sweep
    for mod in (profile_cli, latency, sweep):
        mod.register(verbs)
