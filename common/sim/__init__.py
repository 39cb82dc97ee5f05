"""The driving world (SUMO traffic + our ego, routes and rules) and the gymnasium env that wraps it."""

from gymnasium.envs.registration import register, registry

if "PlanRL/Town-v0" not in registry:
    register(id="PlanRL/Town-v0", entry_point="common.sim.env:PlanRLEnv")
