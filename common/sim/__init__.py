"""The driving world (SUMO traffic + our ego, routes and rules) and the gymnasium env that wraps it."""

from gymnasium.envs.registration import register, registry

from common.env_id import DEFAULT_ENV_ID

if DEFAULT_ENV_ID not in registry:
    # make_vec(..., vectorization_mode="vector_entry_point"): K egos sharing one town (training)
    register(id=DEFAULT_ENV_ID, entry_point="common.sim.env:PlanRLEnv",
             vector_entry_point="common.sim.multi_env:TownVectorEnv")
