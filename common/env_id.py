"""The driving env's gymnasium id, in a module light enough for any service or config to import
(``common.sim`` registers the env under it, and loading that pulls in SUMO)."""

DEFAULT_ENV_ID = "PlanRL/Town-v0"
