"""The env id from processes that never imported the project: a fresh interpreter, and subprocess vector
envs whose env function is pickled by value (a lambda under ``if __name__ == "__main__":``)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from common.env_id import DEFAULT_ENV_ID, QUALIFIED_ENV_ID

ROOT = Path(__file__).resolve().parents[2]
EMPTY_TOWN = 'towns=["grid_small"], vehicles=[0, 1], pedestrians=[0, 1]'


def run_python(script: Path | str, *args: str) -> subprocess.CompletedProcess:
    """A fresh interpreter that finds the checkout but imports nothing of it unless told to."""
    command = [sys.executable, str(script)] if isinstance(script, Path) else [sys.executable, "-c", script]
    environment = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=240, env=environment,
                          cwd=ROOT)


def test_the_qualified_id_is_the_default_id_behind_the_module_that_registers_it():
    module, _, env_id = QUALIFIED_ENV_ID.partition(":")
    assert env_id == DEFAULT_ENV_ID
    script = f"import gymnasium, {module}; print({DEFAULT_ENV_ID!r} in gymnasium.registry)"
    assert run_python(script).stdout.strip() == "True"


def test_a_fresh_process_makes_and_steps_the_env_by_its_qualified_id():
    script = textwrap.dedent(f"""
        import sys
        import gymnasium
        import numpy as np
        assert "common.sim" not in sys.modules, "gymnasium alone must not load the simulator"
        env = gymnasium.make({QUALIFIED_ENV_ID!r}, {EMPTY_TOWN})
        observation, _ = env.reset(seed=0)
        env.step(np.zeros(2, np.float32))
        env.close()
        print(type(env.unwrapped).__name__, observation["bev"].shape)
    """)
    result = run_python(script)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.split()[0] == "PlanRLEnv"


SPAWNING_SCRIPT = """
import sys

import gymnasium
import numpy as np

ENV_ID = sys.argv[1]


def main():
    envs = gymnasium.vector.AsyncVectorEnv(
        [lambda: gymnasium.make(ENV_ID, towns=["grid_small"], vehicles=[0, 1], pedestrians=[0, 1])] * 2,
        context="spawn")
    try:
        observations, _ = envs.reset(seed=[0, 1])
        envs.step(np.zeros((2, 2), np.float32))
        print("stepped", observations["bev"].shape[0])
    finally:
        envs.close()


if __name__ == "__main__":
    main()
"""


@pytest.mark.slow
def test_spawned_vector_env_workers_find_the_env_by_its_qualified_id(tmp_path):
    # the lambda is pickled by value, so the workers import only gymnasium until make names the module
    script = tmp_path / "train_script.py"
    script.write_text(SPAWNING_SCRIPT)
    result = run_python(script, QUALIFIED_ENV_ID)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.split() == ["stepped", "2"]
