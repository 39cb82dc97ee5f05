"""The evaluator's gymnasium env workers (common/evaluator/envs.py)."""

from __future__ import annotations

import gc

import numpy as np

from common.evaluator.envs import Envs, worker
from common.ppo.vector_env import EnvFactory


def test_envs_whose_workers_died_during_a_step_close_without_a_traceback(capfd):
    envs = Envs([EnvFactory("tests.toy_envs:PlanRLTest/TargetReach-v0", {})] * 2, context="spawn", worker=worker)
    envs.reset(seed=0)
    envs.step_async(np.stack([envs.single_action_space.sample()] * 2))
    for process in envs.processes:  # as a stop signal to the process group does, mid-step
        process.kill()
        process.join()
    envs.close()
    assert envs.closed
    del envs
    gc.collect()
    assert "Traceback" not in capfd.readouterr().err
