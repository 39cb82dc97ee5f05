"""The library's layers point one way: planning, control, policy, ppo and wire never load the simulator,
and the wire's messages are its own, not PPO's. Services build on common/ and never on each other.

Each package and all its modules are imported in a fresh interpreter, so what it pulls in is what it
needs, not what an earlier test happened to import (a package's __init__ alone may import nothing).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

SIMULATOR = ("common.sim", "libsumo", "sumolib", "traci")
LOWER_LAYERS = {
    "common.planning": SIMULATOR + ("gymnasium", "torch"),
    "common.control": SIMULATOR + ("gymnasium", "torch"),
    "common.wire": SIMULATOR + ("gymnasium", "common.ppo"),
    "common.policy": SIMULATOR,  # gymnasium's spaces describe its inputs; the sim stays out
    "common.ppo": SIMULATOR,
    "common.events": SIMULATOR + ("gymnasium", "torch", "numpy"),
    "common.vehicle": SIMULATOR + ("gymnasium", "torch", "numpy"),
    "common.polyline": SIMULATOR + ("gymnasium", "torch"),
}


def modules_loaded_by(package: str) -> list[str]:
    probe = (
        f"import importlib, json, pkgutil, sys, {package} as package\n"
        "for module in pkgutil.walk_packages(getattr(package, '__path__', []), package.__name__ + '.'):\n"
        "    importlib.import_module(module.name)\n"
        "print(json.dumps(sorted(sys.modules)))"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return json.loads(result.stdout)


@pytest.mark.parametrize("package", sorted(LOWER_LAYERS))
def test_lower_layer_does_not_import_upper_ones(package):
    forbidden = LOWER_LAYERS[package]
    loaded = [name for name in modules_loaded_by(package) if name.split(".")[0] in forbidden or name.startswith(forbidden)]
    assert loaded == [], f"{package} loads {loaded[:8]}"


COMMON = Path(__file__).resolve().parents[1] / "common"


def runtime_imports(path: Path) -> list[str]:
    """The modules that ``importlib.import_module`` calls in the file name as a string literal or a
    module-level string constant. A name computed at run time (a user's "module:id" env) is the caller's
    choice, not the layer's, and is not listed."""
    tree = ast.parse(path.read_text(), str(path))
    constants = {target.id: node.value.value for node in tree.body if isinstance(node, (ast.Assign, ast.AnnAssign))
                 for target in (node.targets if isinstance(node, ast.Assign) else [node.target])
                 if isinstance(target, ast.Name) and isinstance(node.value, ast.Constant)
                 and isinstance(node.value.value, str)}
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "import_module" \
                and node.args:
            argument = node.args[0]
            if isinstance(argument, ast.Constant) and isinstance(argument.value, str):
                names.append(argument.value)
            elif isinstance(argument, ast.Name) and argument.id in constants:
                names.append(constants[argument.id])
    return names


def test_runtime_imports_are_found(tmp_path):
    """The finder above sees both spellings (so the layer check below can fail)."""
    probe = tmp_path / "probe.py"
    probe.write_text('import importlib\nMODULE = "common.sim.env"\nimportlib.import_module(MODULE)\n'
                     'importlib.import_module("libsumo")\nimportlib.import_module(f"{MODULE}.x")\n')
    assert runtime_imports(probe) == ["common.sim.env", "libsumo"]


@pytest.mark.parametrize("package", sorted(LOWER_LAYERS))
def test_lower_layer_loads_nothing_forbidden_at_run_time(package):
    """A module loaded through importlib escapes the import check above until the call runs: check its name."""
    forbidden = LOWER_LAYERS[package]
    root = COMMON.parent / Path(*package.split("."))
    files = sorted(root.rglob("*.py")) if root.is_dir() else [root.with_suffix(".py")]
    wrong = [f"{path.relative_to(COMMON.parent)} loads {name}" for path in files for name in runtime_imports(path)
             if name.split(".")[0] in forbidden or name.startswith(forbidden)]
    assert wrong == [], "; ".join(wrong)


SERVICES = Path(__file__).resolve().parents[1] / "services"
SERVICE_HELPERS = {"lifecycle", "drivers", "progress", "supervisor"}
"""Shared by the services (startup, heartbeats, checkpoint reading, process restarts): any may import them."""
DISPATCHERS = {"cli", "up"}
"""cli dispatches to every command; up launches the services and prints the results table."""


def services_imported_by(path: Path) -> set[str]:
    """The first name under ``services.`` of each absolute import in the file, nested ones included."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            modules = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # ``from services import results`` names the service in the alias.
            modules = [f"{node.module}.{alias.name}" for alias in node.names] if node.module == "services" else [node.module]
        else:
            continue
        names.update(m.split(".")[1] for m in modules if m.startswith("services."))
    return names


def test_services_import_common_and_shared_helpers_only():
    crossings = []
    for path in sorted(SERVICES.rglob("*.py")):
        own = path.relative_to(SERVICES).parts[0].removesuffix(".py")
        if own in DISPATCHERS:
            continue
        others = services_imported_by(path) - SERVICE_HELPERS - {own}
        crossings += [f"{path.relative_to(SERVICES.parent)} imports services.{name}" for name in sorted(others)]
    assert crossings == [], "domain logic shared by services belongs in common/: " + "; ".join(crossings)


ENV_SIDE = ("common.sim.env", "common.sim.reward", "common.sim.bev", "common.sim.rules", "common.sim.backend")
"""The env and what it scores and draws with: a world backend plugs in behind ``common.sim.backend``."""


def test_env_side_loads_no_simulator_package():
    probe = f"import json, sys\nimport {', '.join(ENV_SIDE)}\nprint(json.dumps(sorted(sys.modules)))"
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    loaded = [name for name in json.loads(result.stdout) if name.split(".")[0] in SIMULATOR[1:]]
    assert loaded == [], f"the env side loads {loaded[:8]}"
