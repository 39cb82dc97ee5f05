"""The PlanRL policy network: Roach's CNN trunk (or a small MLP), a Beta policy head and a value head."""

from common.policy.network import FLAT_OBSERVATION_KEY, SPEED_SETTINGS, ActOutput, Evaluation, Policy, PolicyConfig

__all__ = ["FLAT_OBSERVATION_KEY", "SPEED_SETTINGS", "ActOutput", "Evaluation", "Policy", "PolicyConfig"]
