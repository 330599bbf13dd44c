"""The declared service list (configs/services.yaml), read once for the launcher, the CLI and tests."""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import yaml

SERVICES_FILE = Path(__file__).resolve().parent.parent / "configs" / "services.yaml"


@dataclass(frozen=True)
class ServiceDecl:
    name: str
    entry: str
    command: tuple[str, ...]
    doc: str = ""
    optional: bool = False       # started only when asked for by name

    def main(self) -> Callable[[list[str]], int]:
        module, func = self.entry.split(":")
        return getattr(importlib.import_module(module), func)


def load(path: Path = SERVICES_FILE) -> tuple[tuple[str, ...], list[ServiceDecl]]:
    data = yaml.safe_load(path.read_text())
    services = [ServiceDecl(s["name"], s["entry"], tuple(s["command"]), s.get("doc", ""),
                            bool(s.get("optional", False))) for s in data["services"]]
    return tuple(data["router"]["command"]), services


def find(name: str) -> ServiceDecl:
    _, services = load()
    for s in services:
        if s.name == name:
            return s
    raise KeyError(f"no service named {name!r}; known: {', '.join(s.name for s in services)}")
