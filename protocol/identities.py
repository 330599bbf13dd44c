"""Who the rig's processes are: one identity per service (SROS2's one identity per node), plus the
read-only viewers (`monitor`, a ROS 2 tool too) and the operator's commands (`cli`). The router's
permissions (protocol/acl.py) and each process's credentials (services/security/) are keyed by these."""
from __future__ import annotations

IDENTITIES = ("device", "vision", "tracker", "controller", "orchestrator", "recorder", "scoring",
              "web", "foxglove", "ros2", "monitor", "cli")
SERVICE_IDENTITY = {"hardware_sim": "device"}     # a service whose name is not its identity's


def identity_of(service: str) -> str:
    return SERVICE_IDENTITY.get(service, service)
