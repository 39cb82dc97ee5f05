"""Training towns: procedural by default, CARLA's six with Roach's traffic where asked for ("carla")."""

from __future__ import annotations

import numpy as np
import pytest

from common.sim.carla import CARLA_XODR
from common.sim.training_towns import (
    PROCEDURAL_TOWNS,
    ROACH_TRAFFIC,
    default_training_towns,
    draw_training_town,
    training_towns,
    training_towns_line,
)


def fake_carla(tmp_path, towns=tuple(CARLA_XODR)):
    """A CARLA folder whose maps are empty files: enough to decide which towns there are."""
    folder = tmp_path / "carla"
    (folder / "maps" / "xodr").mkdir(parents=True)
    for town in towns:
        (folder / "maps" / "xodr" / CARLA_XODR[town]).write_text("")
    return folder


def test_procedural_towns_are_drawn_as_the_env_always_drew_them():
    towns = training_towns(PROCEDURAL_TOWNS, (0, 80), (0, 80))
    drawn = draw_training_town(towns, np.random.default_rng(7))
    rng = np.random.default_rng(7)  # the env's old draws, in their order: town, vehicles, pedestrians
    assert drawn == (PROCEDURAL_TOWNS[int(rng.integers(4))], int(rng.integers(0, 80)), int(rng.integers(0, 80)))
    rng, again = np.random.default_rng(3), np.random.default_rng(3)
    fixed = draw_training_town(towns, rng, "grid_small")
    again.integers(4)
    assert fixed == ("grid_small", int(again.integers(0, 80)), int(again.integers(0, 80)))


def test_carla_stands_for_the_six_towns_with_roachs_traffic(tmp_path):
    folder = fake_carla(tmp_path)
    towns = training_towns(("carla",), (0, 80), (0, 80), str(folder))
    assert [town.label for town in towns] == ["Town01", "Town02", "Town03", "Town04", "Town05", "Town06"]
    assert towns[0].name == str(folder / "maps" / "xodr" / "Town01.xodr")
    assert {town.label: (town.vehicles, town.pedestrians) for town in towns} == ROACH_TRAFFIC
    rng = np.random.default_rng(0)
    draws = [draw_training_town(towns, rng) for _ in range(600)]
    by_town = {town.name: town for town in towns}
    assert {name for name, _, _ in draws} == set(by_town)  # every town comes up
    for name, vehicles, pedestrians in draws:
        low, high = by_town[name].vehicles
        assert low <= vehicles < high and by_town[name].pedestrians[0] <= pedestrians < by_town[name].pedestrians[1]
    town2 = [p for name, _, p in draws if name.endswith("Town02.xodr")]
    assert max(town2) >= 150  # Town02's walkers reach past the 80 of the procedural setting
    assert draw_training_town(towns, rng, "Town03")[0].endswith("Town03_pre0910.xodr")
    line = training_towns_line(towns)
    assert line.startswith("training on 6 town(s)") and "Town01 (vehicles 0-149, pedestrians 0-299)" in line


def test_carla_towns_without_their_maps_are_a_clear_error(tmp_path):
    folder = fake_carla(tmp_path, ("Town01", "Town02"))
    with pytest.raises(ValueError, match="missing Town03, Town04, Town05, Town06; give EnvConfig.carla_dir"):
        training_towns(("carla",), (0, 80), (0, 80), str(folder))


def test_the_default_is_carla_only_where_all_six_maps_are(tmp_path):
    assert default_training_towns(fake_carla(tmp_path)) == ("carla",)
    assert default_training_towns(tmp_path / "nowhere") == PROCEDURAL_TOWNS


@pytest.mark.slow
def test_a_training_episode_drives_a_carla_town_with_its_traffic(carla_dir, town_cache):
    from common.sim.env import EnvConfig, PlanRLEnv
    from common.sim.sumo.world import WorldConfig

    config = EnvConfig(towns=("carla",), carla_dir=str(carla_dir), world=WorldConfig(cache_dir=town_cache))
    env = PlanRLEnv(config)
    try:
        _, info = env.reset(seed=1, options={"town": "Town02"})
        assert info["town"].endswith("Town02.xodr") and env.route.length > 500  # Roach: long random routes
        for _ in range(20):
            _, _, terminated, _, info = env.step(np.array([1.0, 0.0], np.float32))
            assert not terminated
        assert info["distance_driven"] > 0.0
    finally:
        env.close()
