"""The driving env's gymnasium id, in a module light enough for any service or config to import
(``common.sim`` registers the env under it, and loading that pulls in SUMO)."""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import os
import sys

DEFAULT_ENV_ID = "PlanRL/Town-v0"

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
    if ":" not in env_id and env_id.startswith("PlanRL/"):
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
    except ModuleNotFoundError:  # the package is there, not the module: gymnasium's import says so
        sys.modules.pop(top, None)
    except BaseException:
        sys.modules.pop(top, None)
        raise


def missing_env(env_id: str) -> str | None:
    """Why gymnasium would not find ``env_id`` (its module does not import, or no such id is registered), or
    None; PlanRL's own ids are not looked up here (that would load the simulator)."""
    module, sep, name = env_id.rpartition(":")
    if not sep and env_id.startswith("PlanRL/"):
        return None
    if sep:
        try:
            import_env_module(module)
        except Exception as error:  # noqa: BLE001 - whatever the user's module raises is the answer
            return f"importing its module {module} failed: {type(error).__name__}: {error}"
        if module not in sys.modules:
            return f"its module {module} is neither installed nor in the working directory {os.getcwd()}"
    import gymnasium

    try:
        gymnasium.spec(name)
    except gymnasium.error.Error as error:
        return str(error)
    return None
