"""Env ids naming their module: found installed, else in the working directory, without touching sys.path."""

from __future__ import annotations

import sys

import gymnasium as gym
import pytest

from common.env_id import env_spec, gymnasium_id, missing_env


ENV_MODULE = '''
import gymnasium as gym
from gymnasium.envs.registration import register, registry

class Still(gym.Env):
    observation_space = gym.spaces.Discrete(1)
    action_space = gym.spaces.Discrete(1)

if "{name}/Still-v0" not in registry:
    register(id="{name}/Still-v0", entry_point=Still)
'''


@pytest.fixture
def folder_package(tmp_path, monkeypatch):
    """A namespace package with an env module in a working directory that is not on sys.path."""
    name = f"cwd_envs_{tmp_path.name.replace('-', '_')}"
    (tmp_path / name).mkdir()
    (tmp_path / name / "envs.py").write_text(ENV_MODULE.format(name=name))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [entry for entry in sys.path if entry not in ("", str(tmp_path))])
    yield name
    for module in [m for m in sys.modules if m == name or m.startswith(f"{name}.")]:
        del sys.modules[module]


def test_a_module_in_the_working_directory_is_imported_and_sys_path_is_left_alone(folder_package):
    path_before = list(sys.path)
    env_id = f"{folder_package}.envs:{folder_package}/Still-v0"
    assert gymnasium_id(env_id) == env_id
    assert sys.path == path_before
    assert gym.spec(f"{folder_package}/Still-v0").id == f"{folder_package}/Still-v0"


def test_a_module_nowhere_is_left_to_gymnasium_to_report(folder_package):
    env_id = f"{folder_package}.missing:{folder_package}/Still-v0"
    assert gymnasium_id(env_id) == env_id
    assert folder_package not in sys.modules
    with pytest.raises(ModuleNotFoundError):
        gym.make(env_id)


def test_env_spec_finds_an_env_in_the_working_directory_and_says_why_one_cannot_be_made(folder_package, tmp_path):
    (tmp_path / folder_package / "broken.py").write_text("import no_such_dependency\n")
    (tmp_path / folder_package / "raising.py").write_text("raise RuntimeError('no licence')\n")
    for module, env, says in (
            (f"{folder_package}.missing", "Still-v0",
             f"its module {folder_package}.missing is neither installed nor in the working directory"),
            ("no_such_package.envs", "Still-v0", "its module no_such_package.envs is neither installed"),
            (f"{folder_package}.broken", "Still-v0", "failed: No module named 'no_such_dependency'"),
            (f"{folder_package}.raising", "Still-v0", "failed: RuntimeError: no licence"),
            (f"{folder_package}.envs", "Moving-v0", "Moving")):
        env_id = f"{module}:{folder_package}/{env}"
        with pytest.raises(ValueError, match="cannot be made") as raised:
            env_spec(env_id)
        assert str(raised.value).startswith(f"env {env_id!r} cannot be made: ") and says in str(raised.value)
        assert missing_env(env_id) == str(raised.value)
    assert env_spec(f"{folder_package}.envs:{folder_package}/Still-v0").id == f"{folder_package}/Still-v0"
    assert missing_env("PlanRL/Anything-v9") is None  # the simulator's own ids are not looked up there
