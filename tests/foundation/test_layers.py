"""One way down: each package imports only packages of lower floors (docs/architecture.md). The
scan reads every import of every module, those inside functions too."""
from __future__ import annotations

import ast
from pathlib import Path

from tests.conftest import ROOT

# Lowest first. A unit may import its own modules and those of lower floors, nothing beside or above.
FLOORS: tuple[tuple[str, ...], ...] = (
    ("protocol",),
    ("services.security",),     # identities, credentials, the permissions from the graph
    ("services.geometry", "services.zconfig"),
    ("services.node",),
    # what other services read with: MCAP reading; then the monitors' model
    ("services.recorder",),
    ("services.monitor",),
    ("services.scene",),        # the rig's 3D scene and the conversions the views share (JPEG, JSON)
    ("services.foxglove", "services.ros2"),   # the live views of the rig for other tools
    ("services.export",),       # recordings as Foxglove and ROS 2 files: the views' mappings, offline
    ("services.device", "services.vision", "services.tracker", "services.controller", "services.scoring",
     "services.web", "orchestrator"),
    ("hardware_sim",),          # a driver behind services/device/driver.py, like any other
    ("orchestrator.bench",),    # benches and truth checks: run the services' cores side by side
    ("orchestrator.cli",),      # the `micron` command: above everything
)
FLOOR = {unit: i for i, units in enumerate(FLOORS) for unit in units}
PACKAGES = ("protocol", "services", "hardware_sim", "orchestrator")


def unit_of(module: str) -> str:
    parts = module.split(".")
    for n in (2, 1):
        if ".".join(parts[:n]) in FLOOR:
            return ".".join(parts[:n])
    raise AssertionError(f"{module} belongs to no floor of {Path(__file__).name}: add its package to FLOORS")


def imports(path: Path) -> list[tuple[str, int]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # `from services import zconfig` names the module services.zconfig
            out += [(f"{node.module}.{a.name}", node.lineno) for a in node.names]
    return [(name, line) for name, line in out if name.split(".")[0] in PACKAGES]


def modules() -> list[tuple[str, Path]]:
    out = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            mod = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            out.append((mod.removesuffix(".__init__"), path))
    return out


def _target_unit(name: str) -> str | None:
    """The unit an imported name lives in (a name like services.zconfig.open_client: its module's)."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        try:
            return unit_of(candidate)
        except AssertionError:
            continue
    return None


def test_every_import_goes_down():
    wrong = []
    for mod, path in modules():
        if mod in PACKAGES:          # a top package's __init__ (its own name only)
            continue
        src = unit_of(mod)
        for name, line in imports(path):
            dst = _target_unit(name)
            if dst is None or dst == src:
                continue
            if FLOOR[dst] >= FLOOR[src]:
                wrong.append(f"{path.relative_to(ROOT)}:{line} ({src}, floor {FLOOR[src]}) imports {name} "
                             f"({dst}, floor {FLOOR[dst]})")
    assert not wrong, "imports that do not go down:\n" + "\n".join(wrong)


def test_cores_do_not_import_zenoh():
    """Only nodes (and the shared skeleton) talk to Zenoh; cores are tested without it."""
    allowed_names = ("node.py", "zconfig.py", "bridge.py")
    wrong = []
    for mod, path in modules():
        unit = unit_of(mod) if mod not in PACKAGES else mod
        if unit in ("orchestrator.cli", "orchestrator.bench") or path.name in allowed_names:
            continue
        if any(name.split(".")[0] == "zenoh" for name, _ in _all_imports(path)):
            wrong.append(str(path.relative_to(ROOT)))
    assert not wrong, f"cores that import zenoh: {wrong}"


def _all_imports(path: Path) -> list[tuple[str, int]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.module, node.lineno))
    return out


MAX_MODULE_LINES = 500


def test_modules_stay_small():
    """A module does one job: past ~500 lines it holds more than one (docs/architecture.md)."""
    big = [f"{path.relative_to(ROOT)}: {n} lines" for _, path in modules()
           if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES]
    assert not big, f"modules over {MAX_MODULE_LINES} lines; cut them along their jobs:\n" + "\n".join(big)
