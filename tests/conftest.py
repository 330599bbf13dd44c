"""Shared fixtures: a real router on a free port, and helpers to start real service processes."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orchestrator.cli.launcher import Launcher, free_port  # noqa: E402

# Real-process sessions here store camera frames raw: the default lossless WebP costs the recorder ~20 %
# of a session's CPU. The formats have their own tests (tests/recorder, tests/vision/test_vision_reprocess),
# and the phantom session (tests/tracker/test_tracker_session.py) records with the default.
os.environ.setdefault("MICRON_RECORD_FRAMES", "raw")
# sessions started without --fidelity run on the software's own model (the CLI's default is realistic);
# the tests of the realistic rig ask for it by name
os.environ.setdefault("MICRON_FIDELITY", "ideal")


@pytest.fixture
def endpoint(monkeypatch) -> str:
    """A free loopback endpoint; clients made in the test connect there."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    monkeypatch.setenv("MICRON_ZENOH_CONNECT", ep)
    monkeypatch.setenv("MICRON_ZENOH_LISTEN", ep)
    return ep


@pytest.fixture
def without_acl(monkeypatch):
    """The router's access control and passwords off, for this test's router, services and clients: for
    tests about a service's own behaviour that play every key from one client (the recorder's inputs, a
    replay), which the router would rightly refuse; tests/security holds what the router enforces."""
    monkeypatch.setenv("MICRON_SECURITY", "off")


@pytest.fixture
def launch(endpoint, tmp_path):
    """Start (a subset of) the service set as real processes; always stopped at the end."""
    started: list[Launcher] = []

    def _launch(only=None, env=None, router=True) -> Launcher:
        la = Launcher(endpoint=endpoint, env=env or {}, only=only, log_dir=tmp_path / "logs")
        la.start(router=router)
        started.append(la)
        return la

    yield _launch
    for la in started:
        la.stop()


def service_logs(tmp_path: Path) -> str:
    d = tmp_path / "logs"
    return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}" for p in sorted(d.glob("*.log"))) if d.exists() else ""
