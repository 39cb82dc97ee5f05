"""PPO for the PlanRL policy: segments, GAE, batches, losses, the update, rollouts and checkpoints."""
