"""Fix-ups of an OpenDRIVE map before netconvert reads it, so the SUMO net keeps what the map says.

Two things netconvert (SUMO 1.28) would otherwise lose:

- **Speed limits.** CARLA gives them per road (``<road><type><speed max="25" unit="mph"/>``); netconvert
  reads only per-lane ``<speed>`` records and gives every other lane its type's default (13.89 m/s). Each
  road's type speeds are written into its lanes, in m/s, where a lane has none of its own.
- **One-sided road links.** A road-to-road link is written at both roads in a well-formed map. The
  pre-0.9.10 Town03 has one road (13, 15 µm long) whose successor is road 14 while road 14 names a
  junction that never mentions it as predecessor; netconvert then leaves road 13 a dead end, and no
  route crosses the roundabout's south-west corner. Such a back link is pointed at the road.

Parking lanes are kept out by netconvert's type map (``towns.import_opendrive``), not here.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

_TO_MPS = {"m/s": 1.0, "mph": 0.44704, "km/h": 1.0 / 3.6, "kmh": 1.0 / 3.6}
"""OpenDRIVE speed units → m/s (no unit: m/s, the standard's default)."""


class OpenDriveError(ValueError):
    """The map cannot be read or names a speed unit we do not know."""


def prepare(source: Path, target: Path) -> dict[str, int]:
    """Write ``source`` with the fix-ups to ``target``; counts of what was changed, by kind."""
    try:
        tree = ET.parse(source)
    except (OSError, ET.ParseError) as error:
        raise OpenDriveError(f"cannot read OpenDRIVE map {source}: {error}") from error
    root = tree.getroot()
    changes = {"lane_speeds": _lane_speeds(root), "road_links": _repair_links(root)}
    tree.write(target, encoding="utf-8", xml_declaration=True)
    return changes


def speed_mps(element: ET.Element) -> float:
    """The ``max`` of a ``<speed>`` element in m/s."""
    unit = element.get("unit", "m/s")
    if unit not in _TO_MPS:
        raise OpenDriveError(f"unknown OpenDRIVE speed unit {unit!r} (know {', '.join(_TO_MPS)})")
    return float(element.get("max")) * _TO_MPS[unit]


def _lane_speeds(root: ET.Element) -> int:
    written = 0
    for road in root.iter("road"):
        limits = sorted(
            (float(kind.get("s", "0")), speed_mps(kind.find("speed")))
            for kind in road.findall("type") if kind.find("speed") is not None
        )
        if not limits:
            continue
        sections = road.findall("lanes/laneSection")
        starts = [float(section.get("s", "0")) for section in sections] + [float("inf")]
        for section, start, end in zip(sections, starts, starts[1:]):
            # The limit in force where the section starts, then each change inside it.
            records = [(0.0, speed) for s, speed in limits if s <= start][-1:]
            records += [(s - start, speed) for s, speed in limits if start < s < end]
            for lane in section.iter("lane"):
                if lane.get("id") == "0" or lane.find("speed") is not None:
                    continue
                for offset, speed in records:
                    ET.SubElement(lane, "speed", {"sOffset": f"{offset:.6f}", "max": f"{speed:.4f}", "unit": "m/s"})
                    written += 1
    return written


def _repair_links(root: ET.Element) -> int:
    roads = {road.get("id"): road for road in root.iter("road")}
    mentioned: dict[str, set[str]] = {}
    """Junction id → the roads its connections name (incoming or connecting)."""
    for junction in root.iter("junction"):
        names = mentioned.setdefault(junction.get("id"), set())
        for connection in junction.iter("connection"):
            names.update((connection.get("incomingRoad"), connection.get("connectingRoad")))
    repaired = 0
    for road in roads.values():
        if road.get("junction", "-1") != "-1":
            continue
        for side in ("predecessor", "successor"):
            link = road.find(f"link/{side}")
            if link is None or link.get("elementType") != "road" or link.get("elementId") not in roads:
                continue
            other = roads[link.get("elementId")]
            back_side = "predecessor" if link.get("contactPoint") == "start" else "successor"
            back = other.find(f"link/{back_side}")
            if back is None:
                links = other.find("link")
                back = ET.SubElement(ET.SubElement(other, "link") if links is None else links, back_side)
            elif back.get("elementType") != "junction":
                continue  # already linked back (or to another road: not ours to guess)
            elif other.get("id") in mentioned.get(back.get("elementId"), set()):
                continue  # the junction does lead there: a connecting road's link, which is fine
            back.attrib.clear()
            back.attrib.update({"elementType": "road", "elementId": road.get("id"),
                                "contactPoint": "start" if side == "predecessor" else "end"})
            repaired += 1
    return repaired
