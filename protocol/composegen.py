"""Generate docker-compose.yml from the graph (configs/services.yaml): `python -m protocol.composegen`
(`--check` exits 1 when the file differs from what the graph gives)."""
from __future__ import annotations

import sys
from pathlib import Path

from protocol import graph

OUT = Path(__file__).resolve().parent.parent / "docker-compose.yml"

HEADER = """\
# Generated from configs/services.yaml by `python -m protocol.composegen`: edit the graph, not this
# file (tests/foundation/test_compose.py checks that they agree and that compose accepts it).
# Clients connect to the router by service name with scouting off (no multicast between containers).
x-service: &service
  build: .
  image: micron-laser:latest
  depends_on: [router]
  restart: unless-stopped
  environment:
{env}
  volumes:
    - ./runs:/app/runs

services:
  router:
    image: eclipse/zenoh:1.10.1
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports: ["7447:7447"]
    restart: unless-stopped
"""

# The environment every service gets (the `environment` of an entry with extras repeats it whole,
# because a YAML merge (<<) replaces a map, it does not extend it).
BASE_ENV = (
    ("MICRON_ZENOH_CONNECT", "tcp/router:7447", ""),
    ("MICRON_NAMESPACE", "${MICRON_NAMESPACE:-micron/rig0}", ""),
    ("MICRON_CLOCK", "${MICRON_CLOCK:-realtime}", ""),
    ("MICRON_SCENARIO", "${MICRON_SCENARIO:-clamped}", ""),
    ("OPENBLAS_NUM_THREADS", '"1"', "deterministic reductions (see orchestrator/cli/launcher.py)"),
    ("OMP_NUM_THREADS", '"1"', ""),
)


def _env_lines(indent: str, extra: dict) -> list[str]:
    lines = []
    for k, v, why in BASE_ENV:
        lines.append(f"{indent}{k}: {v}" + (f"            # {why}" if why else ""))
    lines += [f"{indent}{k}: {v}" for k, v in extra.items()]
    return lines


def _quote(args: tuple[str, ...]) -> str:
    return "[" + ", ".join(f'"{a}"' for a in args) + "]"


def render(g: graph.Graph | None = None) -> str:
    g = g or graph.load_graph()
    out = HEADER.format(env="\n".join(_env_lines("    ", {}))).splitlines()
    for s in g.services:
        out += [f"  {s.name}:", "    <<: *service", f"    command: {_quote(s.command)}"]
        extra = s.compose or {}
        if extra.get("environment"):
            out += ["    environment:"] + _env_lines("      ", extra["environment"])
        if extra.get("ports"):
            out.append(f"    ports: {_quote(tuple(extra['ports']))}")
        if s.optional:      # off unless asked, as with `micron up --ros2`: `docker compose --profile NAME up`
            out.append(f'    profiles: ["{s.name}"]')
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    text = render()
    if argv and argv[0] == "--check":
        return 0 if OUT.exists() and OUT.read_text() == text else 1
    OUT.write_text(text)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
