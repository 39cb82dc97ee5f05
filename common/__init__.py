"""PlanRL's library: planning, control, simulation, policy, PPO and the wire format every service uses."""
