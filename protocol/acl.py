"""The router's `access_control`, generated from the graph (configs/services.yaml): nothing else lists keys.

Each process of the graph runs as one identity (protocol/identities.py; credentials in services/security/); what it may do on the router is
exactly what its graph entry declares, translated to Zenoh's message kinds and flows:

    publishes K    put in                      subscribes K   declare_subscriber in, put out
    serves K       declare_queryable in,       queries K      query in, reply out
                   query out, reply in
    liveliness K   liveliness_token in         watches K      declare_liveliness_subscriber and
                                                              liveliness_query in, liveliness_token
                                                              and reply out

Every identity may also learn where subscribers and queryables are (declare_* out): a client that
does not know of a subscriber never sends its put, so without it a refused put would not even reach
the router to be counted. Anything not granted is denied (`default_permission: deny`).

`check()` holds the graph to the rig's safety rules, so that an edit of the graph that would let,
say, the web monitor write the fire key fails loudly instead of being enforced.
"""
from __future__ import annotations

from dataclasses import dataclass

from protocol import graph as G
from protocol.graph import includes, intersects
from protocol.identities import IDENTITIES, identity_of

# (message, flow) per graph kind
GRANTS = {
    "publishes": (("put", "ingress"),),
    "subscribes": (("declare_subscriber", "ingress"), ("put", "egress")),
    "serves": (("declare_queryable", "ingress"), ("query", "egress"), ("reply", "ingress")),
    "queries": (("query", "ingress"), ("reply", "egress")),
    "liveliness": (("liveliness_token", "ingress"),),
    "watches": (("declare_liveliness_subscriber", "ingress"), ("liveliness_query", "ingress"),
                ("liveliness_token", "egress"), ("reply", "egress")),
}
EVERYONE = (("declare_subscriber", "egress"), ("declare_queryable", "egress"))

# The rig's safety rules: who alone may write or read a key (relative keys; checked against the graph).
ONLY_WRITERS = (
    ("device/asap/**", {"device"}), ("device/camera/**", {"device"}), ("device/laser/**", {"device"}),
    ("device/status", {"device"}), ("sim/truth/**", {"device"}),
    ("device/cmd/goal", {"controller"}), ("device/cmd/laser", {"controller"}),
    ("device/cmd/enable", {"controller"}),   # the servo; the laser arms by two leases:
    ("device/cmd/arm", {"controller"}), ("device/cmd/permit", {"orchestrator"}), ("device/cmd/plan", {"orchestrator"}),
    ("session/state", {"orchestrator"}), ("session/plan", {"orchestrator"}), ("controller/cmd", {"orchestrator"}),
    ("sim/cmd/reset", {"orchestrator"}),
    ("session/cmd", {"web", "cli"}),
)
# Truth is scoring's alone, not even the recorder's: scoring keeps what it read in the run's truth.mcap.
ONLY_READERS = (("sim/truth/**", {"scoring"}),)
READ_ONLY = ("monitor", "foxglove", "recorder", "ros2")   # write nothing in the namespace but their own status
ALL_MESSAGES = ("put", "delete", "declare_subscriber", "declare_queryable", "query", "reply", "liveliness_token",
                "declare_liveliness_subscriber", "liveliness_query")
# A viewer's side of keys outside the namespace (ROS 2's): it may listen, never write
VIEW = (("declare_subscriber", "ingress"), ("declare_liveliness_subscriber", "ingress"), ("liveliness_query", "ingress"),
        ("query", "ingress"), ("put", "egress"), ("liveliness_token", "egress"), ("reply", "egress"))


def external_keys(keys: tuple[str, ...]) -> list[str]:
    """A process's keys outside the namespace. ROS 2's are `<domain>/...` and `@ros2_lv/<domain>/...`: a
    leading `*` (any domain) becomes this rig's ROS_DOMAIN_ID, so that it can never cover the namespace."""
    import os
    domain = os.environ.get("ROS_DOMAIN_ID", "0")
    out = []
    for k in keys:
        parts = k.split("/")
        if parts[0] in ("*", "**"):
            parts[0] = domain
            if len(parts) == 1:
                parts.append("**")
        elif parts[0] == "@ros2_lv" and (len(parts) == 1 or parts[1] in ("*", "**")):
            parts = ["@ros2_lv", domain, "**"]
        out.append("/".join(parts))
    return out


class PolicyError(ValueError):
    """The graph grants what the rig's safety rules forbid."""


@dataclass(frozen=True)
class Grant:
    identity: str
    kind: str
    keys: tuple[str, ...]


def grants(graph: G.Graph | None = None) -> list[Grant]:
    """Every identity's declared keys, per graph kind (processes with no identity get nothing)."""
    graph = graph or G.load_graph()
    by: dict[tuple[str, str], list[str]] = {}
    for proc in graph.services + graph.clients:
        ident = identity_of(proc.name)
        if ident not in IDENTITIES:
            continue
        for kind in G.KINDS:
            for k in getattr(proc, kind):
                keys = by.setdefault((ident, kind), [])
                if k not in keys:
                    keys.append(k)
    return [Grant(i, k, tuple(v)) for (i, k), v in by.items()]


def check(gs: list[Grant]) -> None:
    problems = []
    for key, allowed in ONLY_WRITERS:
        for g in gs:
            if g.kind == "publishes" and g.identity not in allowed and any(intersects(k, key) for k in g.keys):
                problems.append(f"{g.identity} publishes {key} (only {', '.join(sorted(allowed))} may)")
    for key, allowed in ONLY_READERS:
        for g in gs:
            if g.kind == "subscribes" and g.identity not in allowed and any(intersects(k, key) for k in g.keys):
                problems.append(f"{g.identity} subscribes to {key} (only {', '.join(sorted(allowed))} may)")
    for g in gs:
        if g.identity in READ_ONLY and g.kind in ("publishes", "serves", "liveliness"):
            own = {f"{s}/{t}" for s in _services_of(g.identity) for t in ("heartbeat", "status")} | \
                {f"alive/{s}" for s in _services_of(g.identity)}
            extra = [k for k in g.keys if k not in own]
            if extra:
                problems.append(f"{g.identity} is read-only but {g.kind} {extra}")
    if problems:
        raise PolicyError("the graph breaks the rig's access rules: " + "; ".join(problems))


def _services_of(ident: str) -> list[str]:
    return [s.name for s in G.load_graph().services if identity_of(s.name) == ident] or [ident]


def access_control(ns: str, tls: bool, graph: G.Graph | None = None) -> dict:
    """The router's `access_control` section for namespace `ns`. Over TLS a subject is the pair
    (certificate common name, username), so a stolen password alone is not an identity."""
    gs = grants(graph)
    check(gs)
    rules, policies = [], {}
    for g in gs:
        keys = [f"{ns}/{k}" for k in g.keys]
        for message, flow in GRANTS[g.kind]:
            rid = f"{g.identity}:{g.kind}:{message}:{flow}"
            rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": [message], "key_exprs": keys})
            policies.setdefault(g.identity, []).append(rid)
    externals = []
    for proc in (graph or G.load_graph()).services:
        ident = identity_of(proc.name)
        if proc.external and ident in IDENTITIES:
            keys = external_keys(proc.external)
            externals += keys
            for flow in ("ingress", "egress"):
                rid = f"{ident}:external:{flow}"
                rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": list(ALL_MESSAGES),
                              "key_exprs": keys})
                policies.setdefault(ident, []).append(rid)
    if externals:
        for message, flow in VIEW:
            rid = f"monitor:external:{message}:{flow}"
            rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": [message],
                          "key_exprs": sorted(set(externals))})
            policies.setdefault("monitor", []).append(rid)
    for message, flow in EVERYONE:
        rid = f"everyone:{message}:{flow}"
        rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": [message],
                      "key_exprs": [f"{ns}/**"]})
    subjects = []
    for ident in IDENTITIES:
        subj = {"id": ident, "usernames": [ident]}
        if tls:
            subj["cert_common_names"] = [ident]
        subjects.append(subj)
        policies.setdefault(ident, [])
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": [{"id": ident, "subjects": [ident], "rules": rids + [f"everyone:{m}:{f}" for m, f in EVERYONE]}
                     for ident, rids in policies.items()],
    }


def table(graph: G.Graph | None = None) -> list[tuple[str, str, tuple[str, ...]]]:
    """(identity, what it may do, keys) for docs/protocol.md."""
    words = {"publishes": "writes", "subscribes": "reads", "serves": "answers queries on",
             "queries": "queries", "liveliness": "declares liveliness", "watches": "watches liveliness"}
    order = {i: n for n, i in enumerate(IDENTITIES)}
    gs = sorted(grants(graph), key=lambda g: (order[g.identity], list(G.KINDS).index(g.kind)))
    return [(g.identity, words[g.kind], g.keys) for g in gs]
