"""Fixtures of the wire tests: a realistic rollout (sparse BEV, one episode ending with an event)."""

from __future__ import annotations

import numpy as np
import pytest

from common.wire.schema import Rollout


@pytest.fixture(scope="session")
def make_rollout():
    return build_rollout


def build_rollout(steps: int = 8, **changes) -> Rollout:
    rng = np.random.default_rng(0)
    bev = np.zeros((steps, 15, 192, 192), np.uint8)
    bev[:, 0, 60:130, :] = 255  # a road band: sparse like the real raster
    bev[:, 5, 100:110, 90:100] = 255
    fields = dict(
        observations={"bev": bev, "measurements": rng.normal(size=(steps, 6)).astype(np.float32)},
        unit_actions=rng.uniform(0.01, 0.99, (steps, 2)).astype(np.float32),
        log_probs=rng.normal(size=steps).astype(np.float32),
        values=rng.normal(size=steps).astype(np.float32),
        rewards=rng.normal(size=steps).astype(np.float32),
        terminated=np.eye(1, steps, steps - 1, dtype=bool)[0],
        truncated=np.zeros(steps, bool),
        events=np.eye(1, steps, steps - 1, dtype=np.int8)[0] * 2,
        truncation_values=np.zeros(steps, np.float32),
        bootstrap_value=0.25,
        policy_version=3,
        actor_id="actor-0",
        env_index=1,
        sequence=17,
        episode_returns=np.array([4.5], np.float32),
        episode_lengths=np.array([120], np.int64),
        event_counts={"red_light": 1},
    )
    fields.update(changes)
    return Rollout(**fields)


