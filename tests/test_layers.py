"""The library's layers point one way: planning, control, policy, ppo and wire never load the simulator,
and the wire's messages are its own, not PPO's.

Each package and all its modules are imported in a fresh interpreter, so what it pulls in is what it
needs, not what an earlier test happened to import (a package's __init__ alone may import nothing).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

SIMULATOR = ("common.sim", "libsumo", "sumolib", "traci")
LOWER_LAYERS = {
    "common.planning": SIMULATOR + ("gymnasium", "torch"),
    "common.control": SIMULATOR + ("gymnasium", "torch"),
    "common.wire": SIMULATOR + ("gymnasium", "common.ppo"),
    "common.policy": SIMULATOR,  # gymnasium's spaces describe its inputs; the sim stays out
    "common.ppo": SIMULATOR,
    "common.events": SIMULATOR + ("gymnasium", "torch", "numpy"),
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
