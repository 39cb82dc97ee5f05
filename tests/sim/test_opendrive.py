"""OpenDRIVE import: speed limits from the map, one-sided road links repaired, parking lanes left out."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.sim.sumo.opendrive import OpenDriveError, prepare
from common.sim.sumo.road_map import is_car_lane, read_net
from common.sim.routes import LaneGraph, plan_route
from common.sim.sumo.towns import TownError, import_opendrive


def _lanes(parking: bool) -> str:
    def lane(lane_id: int, kind: str, width: float) -> str:
        return (f'<lane id="{lane_id}" type="{kind}" level="false"><link><predecessor id="{lane_id}"/>'
                f'<successor id="{lane_id}"/></link><width sOffset="0" a="{width}" b="0" c="0" d="0"/></lane>')

    right = lane(-1, "driving", 3.5) + (lane(-2, "parking", 2.5) if parking else "")
    return (f'<lanes><laneSection s="0"><left>{lane(1, "driving", 3.5)}</left>'
            f'<center><lane id="0" type="none" level="false"/></center><right>{right}</right></laneSection></lanes>')


def _road(road_id: int, x: float, length: float, links: str, speed: tuple[float, str]) -> str:
    return (f'<road name="r{road_id}" length="{length}" id="{road_id}" junction="-1"><link>{links}</link>'
            f'<type s="0" type="town"><speed max="{speed[0]}" unit="{speed[1]}"/></type>'
            f'<planView><geometry s="0" x="{x}" y="0" hdg="0" length="{length}"><line/></geometry></planView>'
            f'{_lanes(parking=True)}</road>')


def two_roads(unit: str = "km/h") -> str:
    """Road 1 (100 m, 25 mph) runs into road 2 (50 m, 40 km/h), each with a parking lane; road 2 names a
    junction that never mentions it as its predecessor, as road 14 of the pre-0.9.10 Town03 does."""
    return ('<?xml version="1.0"?><OpenDRIVE><header revMajor="1" revMinor="4" name="two_roads"/>'
            + _road(1, 0.0, 100.0, '<successor elementType="road" elementId="2" contactPoint="start"/>', (25, "mph"))
            + _road(2, 100.0, 50.0, '<predecessor elementType="junction" elementId="9"/>', (40, unit))
            + '<junction id="9" name="j"/></OpenDRIVE>')


def test_import_keeps_the_speed_limits_links_the_roads_and_drops_parking_lanes(tmp_path):
    xodr = tmp_path / "two_roads.xodr"
    xodr.write_text(two_roads())
    net = read_net(import_opendrive(xodr, tmp_path / "cache").net_path)
    car = [lane for edge in net.getEdges() if edge.getFunction() == "" for lane in edge.getLanes() if is_car_lane(lane)]
    speeds = {lane.getEdge().getID(): lane.getSpeed() for lane in car}
    assert speeds["-1"] == pytest.approx(25 * 0.44704, abs=0.01) and speeds["-2"] == pytest.approx(40 / 3.6, abs=0.01)
    assert len(car) == 4, "one car lane each way per road: the parking lanes are not imported"
    graph = LaneGraph(net)
    route, _ = plan_route(graph, np.array([[10.0, -1.75], [140.0, -1.75]]))
    assert route.length == pytest.approx(130.0, abs=1.0)
    assert route.speed_limits[0] == pytest.approx(11.18, abs=0.01) and route.speed_limits[-1] == pytest.approx(11.11, abs=0.01)
    assert route.speed_limit_at(5.0) == route.speed_limits[0] and route.speed_limit_at(125.0) == route.speed_limits[-1]


def test_prepare_says_what_it_changed_and_rejects_unknown_units(tmp_path):
    xodr = tmp_path / "two_roads.xodr"
    xodr.write_text(two_roads())
    changes = prepare(xodr, tmp_path / "prepared.xodr")
    assert changes == {"lane_speeds": 6, "road_links": 1}  # 3 lanes of each road; road 2's back link
    xodr.write_text(two_roads(unit="furlong/fortnight"))
    with pytest.raises(OpenDriveError, match="unknown OpenDRIVE speed unit 'furlong/fortnight'"):
        prepare(xodr, tmp_path / "prepared.xodr")
    with pytest.raises(TownError, match="unknown OpenDRIVE speed unit"):
        import_opendrive(xodr, tmp_path / "cache")
    (tmp_path / "broken.xodr").write_text("<OpenDRIVE><road")
    with pytest.raises(OpenDriveError, match="cannot read OpenDRIVE map"):
        prepare(tmp_path / "broken.xodr", tmp_path / "prepared.xodr")


@pytest.mark.slow
def test_carla_towns_keep_their_speed_limits_and_no_traffic_goes_onto_parking_lanes(carla_dir, town_cache):
    def car_lanes(xodr: str) -> list:
        net = read_net(import_opendrive(carla_dir / "maps" / "xodr" / xodr, town_cache).net_path)
        return [lane for edge in net.getEdges() if edge.getFunction() == "" for lane in edge.getLanes() if is_car_lane(lane)]

    town01 = car_lanes("Town01.xodr")
    assert {round(lane.getSpeed(), 2) for lane in town01} == {11.18}  # 25 mph; netconvert's default was 13.89
    for xodr in ("Town03_pre0910.xodr", "Town05_pre0910.xodr"):
        assert min(lane.getSpeed() for lane in car_lanes(xodr)) > 5.0, f"{xodr}: a parking lane (1.39 m/s) was imported"
    town04 = {round(lane.getSpeed() / 0.44704) for lane in car_lanes("Town04.xodr")}
    assert {55, 65} <= town04 and math.isfinite(max(town04))
