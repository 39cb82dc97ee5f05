"""The driving env's gymnasium id, in a module light enough for any service or config to import
(``common.sim`` registers the env under it, and loading that pulls in SUMO)."""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import os
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import gymnasium

DEFAULT_ENV_ID = "PlanRL/Town-v0"

WORLD_REVISION = 4
"""The revision of the world behind ``DEFAULT_ENV_ID``, raised whenever a change makes scores before and
after it incomparable, so that a run's evaluator does not rank checkpoints across it:
2: CARLA's Town03 and Town05 got their traffic lights (9b24c8e); 3: CARLA's towns cycle their lights as
CARLA does, one approach green at a time (eea603c); 4: a walker that gave up waiting for a standing ego
goes round it instead of walking into it (``common.sim.sumo.walkers``)."""

REGISTERING_MODULE = "common.sim"
"""The module whose import registers ``DEFAULT_ENV_ID`` with gymnasium (common/sim/__init__.py)."""

QUALIFIED_ENV_ID = f"{REGISTERING_MODULE}:{DEFAULT_ENV_ID}"
"""The id for ``gymnasium.make`` in a process that has not imported the project: gymnasium 1.x imports the
module before the colon, then looks the id up. Subprocess vector envs whose env function is pickled by
value (a lambda in a notebook or under ``if __name__ == "__main__":``) need it, since gymnasium 1.0
dropped the entry-point plugins through which 0.x registered a package's envs in every process."""


def gymnasium_id(env_id: str) -> str:
    """The id to hand gymnasium: a bare PlanRL id with the module that registers it, so that any process (a
    freshly spawned env process too) finds it without importing the simulator itself; any other id as given,
    its module imported first (``import_env_module``)."""
    if _own(env_id):
        return f"{REGISTERING_MODULE}:{env_id}"
    module, sep, _ = env_id.partition(":")
    if sep:
        import_env_module(module)
    return env_id


def import_env_module(name: str) -> None:
    """Import the module of a "module:Name" env id from the installed packages, else from the working
    directory, as ``python -m`` finds it; where neither has it, the import gymnasium makes next says so.

    The installed ``planrl`` script has its own folder first on sys.path, not the working directory, so
    "tests.toy_envs:PlanRLTest/..." given from the repository root was not found there. Only the env's own
    package is looked up in the working directory, and only when nothing installed has that name: no other
    import of the process resolves differently (a sys.path entry would change them all)."""
    try:
        importlib.import_module(name)
        return
    except ModuleNotFoundError as error:
        top = name.partition(".")[0]
        if error.name != top or top in sys.modules:
            return
    spec = importlib.machinery.PathFinder.find_spec(top, [os.getcwd()])
    if spec is None:
        return
    package = importlib.util.module_from_spec(spec)
    sys.modules[top] = package
    try:
        if spec.loader is not None:  # None: a namespace package, a folder without __init__.py
            spec.loader.exec_module(package)
        importlib.import_module(name)
    except ModuleNotFoundError as error:
        sys.modules.pop(top, None)
        if not _not_there(error, name):
            raise  # the module is there and lacks something it imports
        # the package is there, not the module: gymnasium's import says so
    except BaseException:
        sys.modules.pop(top, None)
        raise


def env_spec(env_id: str) -> gymnasium.envs.registration.EnvSpec:
    """The gymnasium spec registered under ``env_id``, its module imported first (``import_env_module``; for a
    bare PlanRL id the simulator's); ValueError saying why gymnasium cannot make it otherwise."""
    import gymnasium

    module, _, name = env_id.rpartition(":")
    if _own(env_id):
        module = REGISTERING_MODULE
    if module:
        try:
            import_env_module(module)
            if module not in sys.modules:  # left to the importer to report: ask it why
                importlib.import_module(module)
        except ModuleNotFoundError as error:
            if _not_there(error, module):
                raise ValueError(f"env {env_id!r} cannot be made: its module {module} is neither installed nor in "
                                 f"the working directory {os.getcwd()}") from None
            raise ValueError(f"env {env_id!r} cannot be made: importing its module {module} failed: {error}") from None
        except Exception as error:  # noqa: BLE001 - whatever the user's module raises is the answer
            raise ValueError(f"env {env_id!r} cannot be made: importing its module {module} failed: "
                             f"{type(error).__name__}: {error}") from None
    try:
        return gymnasium.spec(name)
    except gymnasium.error.Error as error:
        raise ValueError(f"env {env_id!r} cannot be made: {error}") from None


def missing_env(env_id: str) -> str | None:
    """Why gymnasium would not find ``env_id`` (``env_spec``'s message), or None; PlanRL's own ids are not
    looked up here (that would load the simulator)."""
    if _own(env_id):
        return None
    try:
        env_spec(env_id)
    except ValueError as error:
        return str(error)
    return None


def _own(env_id: str) -> bool:
    """A bare PlanRL id: registered by ``REGISTERING_MODULE``."""
    return ":" not in env_id and env_id.startswith("PlanRL/")


def _not_there(error: ModuleNotFoundError, module: str) -> bool:
    """The import of ``module`` failed because it, or a package above it, is not there (not because
    something it imports is missing)."""
    return error.name is not None and (module == error.name or module.startswith(f"{error.name}."))
