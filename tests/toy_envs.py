"""Small synthetic continuous-control envs for the PPO and training-loop tests.

Registered with gymnasium on import, under ids that spawned env processes can build by themselves:
``gymnasium.make("tests.toy_envs:PlanRLTest/TargetReach-v0")`` imports this module first.

TargetReach
    A point in the square [−1, 1]² must reach a target in the same square.
    Observation: Box((4,)) [x, y, target_x, target_y].
    Action: Box([−1, −1], [1, 1]): a velocity; the point moves by 0.1 × action per step.
    Reward: 10 × (distance before − distance after) per step, so heading straight at the target at full
    speed earns about 10 × the initial distance and a random walk about 0.
    Episode end: terminated on reaching the target (distance < 0.1) or on leaving the square [−w, w]²
    (``info["event"] = "collision"``, reward −1); truncated after 25 steps.
    Info: ``event`` and ``route_completion``, the fraction of the starting distance to the target covered
    (0 when no closer, 1 at the target), standing in for PlanRL/Town-v0's route completion.
    Argument: ``arena_half_width`` w = 1.5.

TargetReachBev
    The same task behind PlanRL's Dict observation: ``bev`` Box(uint8, (15, 144, 144)) with the point and
    the target drawn in channels 0 and 1, and ``measurements`` Box((6,)) = [x, y, target_x, target_y, 0, 0].
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

STEP_SCALE = 0.1
REACH_DISTANCE = 0.1
ARENA_HALF_WIDTH = 1.5
MAX_STEPS = 25


class TargetReach(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, arena_half_width: float = ARENA_HALF_WIDTH) -> None:
        self.arena_half_width = arena_half_width
        self.observation_space = gym.spaces.Box(-2.0, 2.0, (4,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._position = np.zeros(2)
        self._target = np.zeros(2)
        self._start_distance = 0.0

    def _observation(self):
        return np.concatenate([self._position, self._target]).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._position = self.np_random.uniform(-1.0, 1.0, 2)
        self._target = self.np_random.uniform(-1.0, 1.0, 2)
        self._start_distance = float(np.linalg.norm(self._target - self._position))
        return self._observation(), {}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        assert self.action_space.contains(action.astype(np.float32)), f"invalid action {action}"
        before = np.linalg.norm(self._target - self._position)
        self._position = self._position + STEP_SCALE * action
        after = np.linalg.norm(self._target - self._position)
        reward = 10.0 * (before - after)
        covered = 1.0 - after / self._start_distance if self._start_distance > 0 else 1.0
        info = {"event": None, "route_completion": float(np.clip(covered, 0.0, 1.0))}
        terminated = bool(after < REACH_DISTANCE)
        if np.any(np.abs(self._position) > self.arena_half_width):
            terminated, reward, info["event"] = True, -1.0, "collision"
        return self._observation(), float(reward), terminated, False, info


class TargetReachBev(TargetReach):
    BEV_SIZE = 144

    def __init__(self, arena_half_width: float = ARENA_HALF_WIDTH) -> None:
        super().__init__(arena_half_width)
        self.observation_space = gym.spaces.Dict(
            bev=gym.spaces.Box(0, 255, (15, self.BEV_SIZE, self.BEV_SIZE), np.uint8),
            measurements=gym.spaces.Box(-np.inf, np.inf, (6,), np.float32),
        )

    def _observation(self):
        bev = np.zeros((15, self.BEV_SIZE, self.BEV_SIZE), np.uint8)
        for channel, point in enumerate((self._position, self._target)):
            row, column = (np.clip((point + 1.5) / 3.0, 0, 1) * (self.BEV_SIZE - 1)).astype(int)
            bev[channel, row, column] = 255
        measurements = np.concatenate([self._position, self._target, [0.0, 0.0]]).astype(np.float32)
        return {"bev": bev, "measurements": measurements}


TARGET_REACH_ID = "PlanRLTest/TargetReach-v0"
TARGET_REACH_BEV_ID = "PlanRLTest/TargetReachBev-v0"
for _env_id, _entry in ((TARGET_REACH_ID, "TargetReach"), (TARGET_REACH_BEV_ID, "TargetReachBev")):
    if _env_id not in gym.registry:
        gym.register(_env_id, entry_point=f"tests.toy_envs:{_entry}", max_episode_steps=MAX_STEPS)
