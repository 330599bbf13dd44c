"""Generate docker-compose.yml from the graph (configs/services.yaml): `python -m protocol.composegen`
(`--check` exits 1 when the file differs from what the graph gives)."""
from __future__ import annotations

import sys
from pathlib import Path

from protocol import genfile, graph

OUT = Path(__file__).resolve().parent.parent / "docker-compose.yml"

HEADER = """\
# Generated from configs/services.yaml by `python -m protocol.composegen`: edit the graph, not this
# file (tests/foundation/test_compose.py checks that they agree and that compose accepts it).
# Clients connect to the router by service name with scouting off (no multicast between containers),
# over mutual TLS, each as its own identity: its certificate, key and password are its secrets, made by
# `micron up` (or `micron credentials`) in MICRON_STATE_DIR (default .micron/ here; never committed).
# The router is `micron router` from this image (the access control generated from the graph) and is
# published on the host's loopback; MICRON_ROUTER_BIND=0.0.0.0 opens it to other hosts (still mTLS).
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
    build: .
    image: micron-laser:latest
    command: ["micron", "router", "--listen", "tls/0.0.0.0:7447"]
    environment:
      MICRON_NAMESPACE: ${{MICRON_NAMESPACE:-micron/rig0}}
      MICRON_CREDENTIALS: /run/secrets
    secrets:
{router_secrets}
    ports: ["${{MICRON_ROUTER_BIND:-127.0.0.1}}:7447:7447"]
    restart: unless-stopped
"""

# The environment every service gets (the `environment` of an entry with extras repeats it whole,
# because a YAML merge (<<) replaces a map, it does not extend it).
BASE_ENV = (
    ("MICRON_ZENOH_CONNECT", "tls/router:7447", ""),
    ("MICRON_CREDENTIALS", "/run/secrets", "this service's own secrets, below"),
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


ROUTER_FILES = ("ca.pem", "cert.pem", "key.pem", "usrpwd.txt")
IDENTITY_FILES = ("ca.pem", "cert.pem", "key.pem", "password")
STATE = "${MICRON_STATE_DIR:-./.micron}"


def _secrets(prefix: str, files: tuple[str, ...]) -> list[str]:
    return [f"      - {{source: {prefix}_{f.split('.')[0]}, target: {f}}}" for f in files]


def render(g: graph.Graph | None = None) -> str:
    from protocol.identities import identity_of
    g = g or graph.load_graph()
    out = HEADER.format(env="\n".join(_env_lines("    ", {})),
                        router_secrets="\n".join(_secrets("router", ROUTER_FILES))).splitlines()
    files: list[tuple[str, str]] = [(f"router_{f.split('.')[0]}", f"{STATE}/router/{f}") for f in ROUTER_FILES]
    for s in g.services:
        ident = identity_of(s.name)
        mine = IDENTITY_FILES + (("token",) if ident == "web" else ())
        files += [(f"{ident}_{f.split('.')[0]}", f"{STATE}/identities/{ident}/{f}") for f in mine]
        out += [f"  {s.name}:", "    <<: *service", f"    command: {_quote(s.command)}",
                "    secrets:"] + _secrets(ident, mine)
        extra = s.compose or {}
        if extra.get("environment"):
            out += ["    environment:"] + _env_lines("      ", extra["environment"])
        if extra.get("ports"):
            out.append(f"    ports: {_quote(tuple(extra['ports']))}")
        if s.optional:      # off unless asked, as with `micron up --ros2`: `docker compose --profile NAME up`
            out.append(f'    profiles: ["{s.name}"]')
    out += ["", "secrets:"] + [f"  {name}: {{file: \"{path}\"}}" for name, path in files]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    return genfile.main(render, OUT, argv)


if __name__ == "__main__":
    sys.exit(main())
