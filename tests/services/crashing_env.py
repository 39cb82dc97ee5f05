"""A toy env whose simulator "dies" once per process: to test that an actor restarts its envs.

``gymnasium.make("tests.services.crashing_env:PlanRLTest/CrashingTargetReach-v0")``: TargetReach
(tests/toy_envs.py) whose first instance in a process raises on its ``CRASH_AT_STEP``-th step, as a
libsumo simulation does when SUMO exits under it. Instances made after the crash run normally.
"""

from __future__ import annotations

import gymnasium as gym

from tests.toy_envs import TargetReach

CRASH_AT_STEP = 40
_crashed_in_this_process = False


class CrashingTargetReach(TargetReach):
    def __init__(self) -> None:
        super().__init__()
        self._steps = 0
        self._will_crash = not _crashed_in_this_process

    def step(self, action):
        global _crashed_in_this_process
        self._steps += 1
        if self._will_crash and self._steps >= CRASH_AT_STEP:
            _crashed_in_this_process = True
            raise RuntimeError("simulated simulator crash")
        return super().step(action)


CRASHING_ID = "PlanRLTest/CrashingTargetReach-v0"
if CRASHING_ID not in gym.registry:
    gym.register(CRASHING_ID, entry_point="tests.services.crashing_env:CrashingTargetReach", max_episode_steps=25)
