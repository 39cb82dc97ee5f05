"""Background traffic in real SUMO: NPC junction settings, and stuck NPCs and walkers taken out before the ego
is blocked."""

from __future__ import annotations

import libsumo
import pytest

from common.sim.sumo.traffic import TrafficConfig
from common.sim.sumo.world import World, WorldConfig
from common.vehicle import VehicleControl


@pytest.fixture
def world(town_cache):
    with World(WorldConfig(cache_dir=town_cache)) as world:
        yield world


def test_an_npc_stuck_for_its_patience_is_taken_out_and_the_standing_ego_is_not(town_cache):
    config = WorldConfig(cache_dir=town_cache, traffic=TrafficConfig(patience=3.0))
    with World(config) as world:
        world.reset("grid_two_lane", seed=0, vehicles=10)
        stuck = next(v for v in libsumo.vehicle.getIDList() if v != "ego")
        libsumo.vehicle.setSpeed(stuck, 0.0)  # as a car locked in a junction deadlock
        for _ in range(60):
            world.step(VehicleControl(brake=1.0))
        assert stuck not in libsumo.vehicle.getIDList()
        assert "ego" in libsumo.vehicle.getIDList()
        assert libsumo.vehicle.getIDCount() - 1 + len(libsumo.simulation.getPendingVehicles()) >= 9  # replaced


def test_a_walker_frozen_while_sumo_says_it_walks_is_taken_out_and_a_waiting_one_is_not(town_cache, monkeypatch):
    config = WorldConfig(cache_dir=town_cache, traffic=TrafficConfig(patience=3.0))
    with World(config) as world:
        world.reset("grid_two_lane", seed=0, pedestrians=6)
        frozen, waiting, *walking = libsumo.person.getIDList()
        for person in (frozen, waiting):
            libsumo.person.setSpeed(person, 0.0)
        # SUMO's glitch (see Traffic.remove_stuck): the frozen one still reports its walking speed
        speed = libsumo.person.getSpeed
        monkeypatch.setattr(libsumo.person, "getSpeed", lambda person: 1.37 if person == frozen else speed(person))
        for _ in range(60):
            world.step(VehicleControl(brake=1.0))
        present = libsumo.person.getIDList()
        assert frozen not in present and waiting in present and set(walking) <= set(present)
        assert libsumo.person.getIDCount() >= 6  # replaced


def test_npcs_get_the_junction_settings_of_their_type(world):
    world.reset("grid_two_lane", seed=0, vehicles=5)
    npc = world.config.traffic.vehicle_type
    assert float(libsumo.vehicletype.getParameter(npc, "junctionModel.jmCrossingGap")) == 3.0
    assert libsumo.vehicletype.getImpatience(npc) == pytest.approx(0.5)
