"""Listen to heartbeats: which services are alive, with pid, version and uptime."""
from __future__ import annotations

import time

import protocol
from protocol import keys as K
from protocol import messages as m
from services import zconfig


def collect_heartbeats(endpoint: str | None = None, seconds: float = 1.5,
                       until: set[str] | None = None, ns: str | None = None,
                       on_beat=None) -> dict[str, m.Heartbeat]:
    """Heartbeats heard within `seconds` (or until every name in `until` was heard); `on_beat(names)`
    is called with the names heard so far whenever a new one is heard."""
    beats: dict[str, m.Heartbeat] = {}

    def on_sample(sample) -> None:
        try:
            hb = protocol.decode(sample.payload.to_bytes(), m.Heartbeat, str(sample.key_expr))
        except protocol.DecodeError:
            return
        beats[hb.service] = hb

    with zconfig.open_client(endpoint) as session:
        sub = session.declare_subscriber(K.key("*/heartbeat", ns), on_sample)
        deadline = time.monotonic() + seconds
        heard = 0
        while time.monotonic() < deadline:
            if on_beat is not None and len(beats) != heard:
                heard = len(beats)
                on_beat(set(beats))
            if until is not None and until <= set(beats):
                break
            time.sleep(0.05)
        sub.undeclare()
    return beats


def wait_for_services(names: list[str], endpoint: str | None = None, timeout_s: float = 20.0,
                      on_beat=None) -> dict[str, m.Heartbeat]:
    return collect_heartbeats(endpoint, seconds=timeout_s, until=set(names), on_beat=on_beat)


def print_status(beats: dict[str, m.Heartbeat], expected: list[str]) -> None:
    print(f"{'service':<14}{'state':<8}{'pid':>8}  {'version':<9}{'uptime s':>9}{'rejected':>10}")
    for name in list(expected) + sorted(set(beats) - set(expected)):
        hb = beats.get(name)
        if hb is None:
            print(f"{name:<14}{'silent':<8}{'-':>8}  {'-':<9}{'-':>9}{'-':>10}")
        else:
            print(f"{name:<14}{'alive':<8}{hb.pid:>8}  {hb.version:<9}{hb.uptime_s:>9.1f}{hb.rejected:>10}")
