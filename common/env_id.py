"""The driving env's gymnasium id, in a module light enough for any service or config to import
(``common.sim`` registers the env under it, and loading that pulls in SUMO)."""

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
    freshly spawned env process too) finds it without importing the simulator itself; any other id as given."""
    if ":" not in env_id and env_id.startswith("PlanRL/"):
        return f"{REGISTERING_MODULE}:{env_id}"
    return env_id
