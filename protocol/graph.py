"""The graph (configs/services.yaml): every process and the keys it publishes, subscribes, serves and
queries. The launcher, docker-compose.yml, docs/protocol.md and each node's declaration check read it
from here, so "who writes this key" has one answer.

Keys are relative to the namespace and may be key expressions (`*` one chunk, `**` any number).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Callable

import yaml

GRAPH_FILE = Path(__file__).resolve().parent.parent / "configs" / "services.yaml"

KINDS = ("publishes", "subscribes", "serves", "queries", "liveliness", "watches")
IMPLICIT_PUBLISHES = ("{name}/heartbeat", "{name}/status")   # the node skeleton's own, for every service
IMPLICIT_LIVELINESS = ("alive/{name}",)                       # likewise: what supervision watches


class GraphError(ValueError):
    """The graph file is malformed, or code declared a key its service does not list."""


@dataclass(frozen=True)
class ServiceDecl:
    name: str
    entry: str = ""
    command: tuple[str, ...] = ()
    doc: str = ""
    publishes: tuple[str, ...] = ()
    subscribes: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()
    queries: tuple[str, ...] = ()
    liveliness: tuple[str, ...] = ()
    watches: tuple[str, ...] = ()
    compose: dict = field(default_factory=dict, compare=False, hash=False)
    optional: bool = False                 # started only when asked for by name
    external: tuple[str, ...] = ()         # absolute key expressions it declares outside the namespace

    def main(self) -> Callable[[list[str]], int]:
        module, func = self.entry.split(":")
        return getattr(importlib.import_module(module), func)

    def allows(self, kind: str, key: str) -> bool:
        """Whether this process may declare `key` (relative; may itself be an expression) as `kind`."""
        return any(includes(p, key) for p in getattr(self, kind))


@dataclass(frozen=True)
class Graph:
    router_command: tuple[str, ...]
    services: tuple[ServiceDecl, ...]
    clients: tuple[ServiceDecl, ...]

    def find(self, name: str) -> ServiceDecl:
        for s in self.services + self.clients:
            if s.name == name:
                return s
        raise KeyError(f"no service named {name!r} in {GRAPH_FILE.name}; known: "
                       + ", ".join(s.name for s in self.services))

    def who(self, kind: str, key: str, clients: bool = True, touching: bool = False) -> list[str]:
        """The processes whose `kind` list covers `key` (a key, or an expression such as `*/heartbeat`);
        with `touching`, those that declare any key the expression matches (`lockstep/vision` for
        `lockstep/*`)."""
        procs = self.services + (self.clients if clients else ())
        if touching:
            return [s.name for s in procs if any(intersects(p, key) for p in getattr(s, kind))]
        return [s.name for s in procs if s.allows(kind, key)]


def _decl(raw: dict, service: bool) -> ServiceDecl:
    if not isinstance(raw, dict) or "name" not in raw:
        raise GraphError(f"{GRAPH_FILE.name}: every entry needs a name: {raw!r}")
    name = raw["name"]
    unknown = set(raw) - {"name", "entry", "command", "doc", "compose", "optional", "external", *KINDS}
    if unknown:
        raise GraphError(f"{GRAPH_FILE.name}: {name}: unknown fields {sorted(unknown)}; allowed: name, entry, "
                         f"command, doc, compose, optional, external, {', '.join(KINDS)}")
    if service and not (raw.get("entry") and raw.get("command")):
        raise GraphError(f"{GRAPH_FILE.name}: service {name} needs an entry and a command")
    lists = {}
    for kind in KINDS:
        keys = raw.get(kind) or []
        if not isinstance(keys, list) or not all(isinstance(k, str) and k and not k.startswith("/") for k in keys):
            raise GraphError(f"{GRAPH_FILE.name}: {name}.{kind} must be a list of relative keys, got {keys!r}")
        lists[kind] = tuple(keys)
    if service:
        lists["publishes"] += tuple(k.format(name=name) for k in IMPLICIT_PUBLISHES)
        lists["liveliness"] += tuple(k.format(name=name) for k in IMPLICIT_LIVELINESS)
    return ServiceDecl(name=name, entry=raw.get("entry", ""), command=tuple(raw.get("command", ())),
                       doc=raw.get("doc", ""), compose=dict(raw.get("compose") or {}),
                       optional=bool(raw.get("optional", False)), external=tuple(raw.get("external") or ()), **lists)


def parse(data: dict) -> Graph:
    try:
        router = tuple(data["router"]["command"])
        services = tuple(_decl(s, True) for s in data["services"])
    except (KeyError, TypeError) as exc:
        raise GraphError(f"{GRAPH_FILE.name}: needs router.command and a services list ({exc})") from None
    clients = tuple(_decl(c, False) for c in data.get("clients") or [])
    names = [s.name for s in services + clients]
    if len(set(names)) != len(names):
        raise GraphError(f"{GRAPH_FILE.name}: duplicate names in {names}")
    return Graph(router, services, clients)


@lru_cache(maxsize=4)
def _load_cached(path: str, mtime_ns: int) -> Graph:
    return parse(yaml.safe_load(Path(path).read_text()))


def load_graph(path: Path = GRAPH_FILE) -> Graph:
    return _load_cached(str(path), path.stat().st_mtime_ns)


def load(path: Path = GRAPH_FILE) -> tuple[tuple[str, ...], list[ServiceDecl]]:
    """(router command, services in start order): what the launcher runs."""
    g = load_graph(path)
    return g.router_command, list(g.services)


def services() -> list[ServiceDecl]:
    return list(load_graph().services)


def service_names() -> list[str]:
    return [s.name for s in load_graph().services]


def find(name: str) -> ServiceDecl:
    return load_graph().find(name)


# ---------------------------------------------------------------- key expressions
def _chunks(expr: str) -> tuple[str, ...]:
    return tuple(expr.strip("/").split("/"))


def includes(pattern: str, expr: str) -> bool:
    """Whether every key `expr` matches is matched by `pattern` (`*` one chunk, `**` any number)."""
    p, e = _chunks(pattern), _chunks(expr)

    @lru_cache(maxsize=None)
    def inc(i: int, j: int) -> bool:
        if i == len(p):
            return j == len(e)
        if p[i] == "**":
            return inc(i + 1, j) or (j < len(e) and inc(i, j + 1))
        if j == len(e) or e[j] == "**":
            return False
        if p[i] == "*" or p[i] == e[j]:   # a literal pattern chunk never covers an expression's `*`
            return inc(i + 1, j + 1)
        return False

    return inc(0, 0)


def intersects(a: str, b: str) -> bool:
    """Whether some key matches both expressions."""
    x, y = _chunks(a), _chunks(b)

    @lru_cache(maxsize=None)
    def meet(i: int, j: int) -> bool:
        if i == len(x) and j == len(y):
            return True
        if i < len(x) and x[i] == "**":
            return meet(i + 1, j) or (j < len(y) and meet(i, j + 1))
        if j < len(y) and y[j] == "**":
            return meet(i, j + 1) or (i < len(x) and meet(i + 1, j))
        if i == len(x) or j == len(y):
            return False
        if x[i] == "*" or y[j] == "*" or x[i] == y[j]:
            return meet(i + 1, j + 1)
        return False

    return meet(0, 0)
