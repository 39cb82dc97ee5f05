"""Towns: procedural SUMO nets from a seed, OpenDRIVE maps through netconvert, cached on disk.

A procedural town is made in three passes (``../shared/notes/sumo.md`` A1): ``netgenerate`` writes a grid
or random network as plain XML; we rewrite it (node positions jittered, some roads bent into arcs, the
junction control of every inner node drawn from traffic light, all-way stop, priority stop, priority and
right-before-left); ``netconvert`` builds the net with sidewalks and crossings. Each kind of control is
dealt out before any is repeated, so a town with at least five inner junctions has all of them.

Builds are cached under ``cache_dir`` (default ``~/.cache/planrl/towns``, or ``$PLANRL_TOWN_CACHE``) in a
folder keyed by the spec, the seed and the SUMO version, written under a temporary name and renamed, so a
second load only reads the file and concurrent builders never see half a net.

CARLA maps: ``import_opendrive(path)`` converts a ``.xodr`` (after ``opendrive.prepare``'s fix-ups: the
roads' speed limits, one-sided links; parking lanes left out); the net keeps OpenDRIVE coordinates
shifted by its ``netOffset``, and CARLA (x, y) = OpenDRIVE (x, −y) (``carla_to_net`` does both). A map
that declares no signals takes its traffic lights from a net of the same town beside it (``_light_donor``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import json
import math
import os
import re
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Literal

import numpy as np

from common.sim.sumo import opendrive

JunctionKind = Literal["traffic_light", "allway_stop", "priority_stop", "priority", "right_before_left"]
JUNCTION_KINDS: tuple[JunctionKind, ...] = (
    "traffic_light",
    "allway_stop",
    "priority_stop",
    "priority",
    "right_before_left",
)


class TownError(RuntimeError):
    """A town could not be built or read; the message names the tool, the input and SUMO's complaint."""


@dataclasses.dataclass(frozen=True)
class TownSpec:
    """How to generate one procedural town; the same spec and seed give the same net."""

    layout: Literal["grid", "random"] = "grid"
    """Grid of blocks (netgenerate --grid) or an irregular random network (netgenerate --rand)."""
    size: int = 4
    """Grid: junctions per side. Random: netgenerate growth iterations (about one junction each)."""
    block_length: float = 120.0
    """Grid: distance between junctions; random: the longest road between junctions [m]."""
    lanes: Literal[1, 2] = 2
    """Car lanes per direction (the most, when ``mixed_lanes``)."""
    mixed_lanes: bool = False
    """Each road draws 1..lanes lanes per direction."""
    jitter: float = 0.0
    """Grid junctions are moved by up to this much in x and y, so roads meet at odd angles [m]."""
    curved_fraction: float = 0.0
    """Share of roads bent into a smooth bulge of 10–20 % of their length."""
    junction_weights: tuple[float, float, float, float, float] = (2.0, 1.0, 1.0, 1.0, 1.0)
    """Relative frequency of traffic_light, allway_stop, priority_stop, priority, right_before_left."""
    lane_width: float = 3.5
    """[m]; SUMO's default 3.2 m is narrow for a 2.09 m wide ego."""
    speed_limit: float = 13.89
    """[m/s] (50 km/h)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.layout not in ("grid", "random"):
            raise ValueError(f"layout must be 'grid' or 'random', got {self.layout!r}")
        if self.size < 2:
            raise ValueError(f"size must be at least 2, got {self.size}")
        if self.block_length < 40.0:
            raise ValueError(f"block_length must be at least 40 m (junctions need room), got {self.block_length}")
        if self.lanes not in (1, 2):
            raise ValueError(f"lanes must be 1 or 2, got {self.lanes}")
        if not 0.0 <= self.jitter <= 0.25 * self.block_length:
            raise ValueError(f"jitter must be in [0, block_length/4], got {self.jitter}")
        if not 0.0 <= self.curved_fraction <= 1.0:
            raise ValueError(f"curved_fraction must be in [0, 1], got {self.curved_fraction}")
        if len(self.junction_weights) != len(JUNCTION_KINDS) or min(self.junction_weights) < 0:
            raise ValueError(f"junction_weights needs {len(JUNCTION_KINDS)} non-negative numbers")
        if sum(self.junction_weights) <= 0:
            raise ValueError("junction_weights must not all be zero")
        if not 2.5 <= self.lane_width <= 5.0:
            raise ValueError(f"lane_width must be in [2.5, 5] m, got {self.lane_width}")


@dataclasses.dataclass(frozen=True)
class Town:
    """A built town: the SUMO net file and where it came from."""

    name: str
    net_path: Path
    source: Literal["procedural", "opendrive", "sumo"]


TOWNS: dict[str, TownSpec] = {
    # Like CARLA's Town01/02: small, one lane each way, mostly right angles.
    "grid_small": TownSpec(layout="grid", size=3, block_length=110.0, lanes=1, seed=1),
    "grid_one_lane": TownSpec(layout="grid", size=5, block_length=100.0, lanes=1, jitter=10.0, seed=2),
    # Two lanes each way, some roads narrowing to one.
    "grid_two_lane": TownSpec(layout="grid", size=4, block_length=130.0, lanes=2, mixed_lanes=True, seed=3),
    # Bent roads and skewed junctions.
    "curvy_grid": TownSpec(
        layout="grid", size=4, block_length=130.0, lanes=2, mixed_lanes=True, jitter=20.0,
        curved_fraction=0.4, seed=4,
    ),
    # Irregular networks (netgenerate --rand), small and large.
    "irregular_small": TownSpec(layout="random", size=20, block_length=180.0, lanes=1, seed=5),
    "irregular_large": TownSpec(layout="random", size=45, block_length=200.0, lanes=2, mixed_lanes=True, seed=6),
    "grid_large": TownSpec(
        layout="grid", size=7, block_length=120.0, lanes=2, mixed_lanes=True, jitter=12.0,
        curved_fraction=0.2, seed=7,
    ),
}
"""The shipped procedural towns, by name."""

TRAINING_TOWNS: tuple[str, ...] = ("grid_one_lane", "grid_two_lane", "curvy_grid", "irregular_large")
EVALUATION_TOWNS: tuple[str, ...] = ("grid_small", "irregular_small", "grid_large")
"""Towns held out of training, like CARLA's Town02 and Town05 in the leaderboard 'new town' split."""


def sumo_version() -> str:
    return importlib.metadata.version("eclipse-sumo")


def sumo_binary(tool: str) -> str:
    """Path of a SUMO binary inside the wheel, skipping the slow Python wrapper on PATH."""
    import sumo

    path = Path(sumo.SUMO_HOME) / "bin" / tool
    if not path.exists():
        raise TownError(f"SUMO tool {tool} not found at {path}; is the eclipse-sumo wheel installed?")
    return str(path)


def default_cache_dir() -> Path:
    return Path(os.environ.get("PLANRL_TOWN_CACHE", Path.home() / ".cache" / "planrl" / "towns"))


def load_town(town: str | Path, cache_dir: Path | None = None) -> Town:
    """A shipped town by name, an OpenDRIVE ``.xodr`` (imported and cached) or a ready ``.net.xml``."""
    if isinstance(town, str) and town in TOWNS:
        return build_town(town, TOWNS[town], cache_dir)
    path = Path(town)
    if path.suffix == ".xodr":
        return import_opendrive(path, cache_dir)
    if path.name.endswith(".net.xml"):
        if not path.is_file():
            raise TownError(f"SUMO net {path} does not exist")
        return Town(path.name.removesuffix(".net.xml"), path, "sumo")
    raise TownError(
        f"unknown town {town!r}: use one of {', '.join(TOWNS)}, a .xodr file or a .net.xml file"
    )


def build_town(name: str, spec: TownSpec, cache_dir: Path | None = None) -> Town:
    """Generate (or find in the cache) the net of ``spec``."""
    folder = _cache_folder(cache_dir, name, {"kind": "procedural", **dataclasses.asdict(spec)})
    net = folder / "town.net.xml"
    if not net.is_file():
        _build_atomically(folder, lambda work: _generate(spec, work))
    return Town(name, net, "procedural")


OPENDRIVE_TYPES = """<types>
    <type id="driving" priority="1" speed="13.89" width="3.65"
          disallow="pedestrian tram rail_urban rail rail_electric rail_fast ship container cable_car subway aircraft wheelchair scooter drone"/>
    <type id="parking" discard="true"/>
</types>
"""
"""netconvert's lane types for OpenDRIVE: driving lanes as its own default, parking lanes dropped.

By default netconvert imports parking lanes as car lanes at 5 km/h; traffic then spawns and routes on
them (31 % of Town03's spawn weight). Giving a type file replaces all of netconvert's predefined types,
so only these two are known and no other lane type is imported (CARLA's maps use no stop, mwyEntry,
mwyExit or special1 lanes). The default speed is for lanes whose road carries no speed record."""

CARLA_LIGHT_CYCLE = ["--tls.layout", "incoming", "--tls.green.time", "10", "--tls.yellow.time", "3",
                     "--tls.allred.time", "2"]
"""netconvert's light programs as CARLA runs a junction's lights: one approach green at a time, in turn
(10 s green, 3 s yellow, 2 s all red: CARLA's defaults). netconvert's own layout gives opposite approaches
green together, with left turns yielding to oncoming traffic, a conflict CARLA's towns never pose."""

_OPENDRIVE_IMPORT = 3
"""Version of the import settings above and of ``opendrive.prepare``: part of the cache key."""


def import_opendrive(xodr: Path, cache_dir: Path | None = None) -> Town:
    """Convert an OpenDRIVE map with netconvert (cached by the file's content and the import settings).

    The map first gets ``opendrive.prepare``'s fix-ups (road speed limits onto lanes, one-sided links).
    """
    xodr = Path(xodr)
    if not xodr.is_file():
        raise TownError(f"OpenDRIVE map {xodr} does not exist")
    content = xodr.read_bytes()
    key = {"kind": "opendrive", "sha256": hashlib.sha256(content).hexdigest()[:16], "import": _OPENDRIVE_IMPORT}
    donor = _light_donor(xodr, content)
    if donor is not None:
        key["lights"] = hashlib.sha256(donor.read_bytes()).hexdigest()[:16]
    name = xodr.name.removesuffix(".xodr")
    folder = _cache_folder(cache_dir, name, key)
    net = folder / "town.net.xml"
    if not net.is_file():

        def convert(work: Path) -> None:
            try:
                opendrive.prepare(xodr, work / "prepared.xodr")
            except opendrive.OpenDriveError as error:
                raise TownError(str(error)) from error
            (work / "types.xml").write_text(OPENDRIVE_TYPES)
            command = [
                sumo_binary("netconvert"), "--opendrive-files", str(work / "prepared.xodr"),
                "--type-files", str(work / "types.xml"), "--no-turnarounds",
                # netconvert imports only driving lanes; guessed sidewalks give pedestrians a place.
                "--sidewalks.guess", "--crossings.guess", "--junctions.corner-detail", "5", *CARLA_LIGHT_CYCLE,
                "--no-warnings", "-o", str(work / "town.net.xml"),
            ]
            _run(command, f"importing {xodr}")
            if donor is not None:
                # The same import again with the lights set, so that nothing else in the net differs.
                lit = matching_junctions(work / "town.net.xml", traffic_light_positions(donor))
                if lit:
                    _run(command + ["--tls.set", ",".join(lit)], f"importing {xodr} with the lights of {donor}")
            (work / "prepared.xodr").unlink()

        _build_atomically(folder, convert)
    return Town(name, net, "opendrive")


LIGHT_MATCH_RADIUS = 10.0
"""Farthest a junction of the imported map may lie from the donor's traffic light it takes [m]. CARLA's
pre-0.9.10 Town03 and Town05 put their lit junctions within 8 m of where the 0.9.10 maps have them."""


def _light_donor(xodr: Path, content: bytes) -> Path | None:
    """The net a map without signals takes its traffic lights from: ``<maps>/sumo_net/<town>.net.xml``
    for ``<maps>/xodr/<town>[_suffix].xodr``, the layout of the CARLA data folder.

    CARLA's pre-0.9.10 Town03 and Town05 declare no signals (CARLA places their lights as actors of
    the level, not in the map), so netconvert makes none; the folder's nets, converted from the 0.9.10
    maps, hold 11 and 15 of them.
    """
    if re.search(rb"<signal\b", content):
        return None
    donor = xodr.parent.parent / "sumo_net" / f"{xodr.stem.split('_')[0]}.net.xml"
    return donor if donor.is_file() else None


def traffic_light_positions(net_path: Path) -> np.ndarray:
    """(N, 2) positions of a net's traffic-light junctions in the source map's frame (netOffset taken off)."""
    lit = [(x, y) for _, kind, x, y in _junctions(net_path) if kind == "traffic_light"]
    return np.asarray(lit, dtype=float).reshape(-1, 2)


def matching_junctions(net_path: Path, positions: np.ndarray, radius: float = LIGHT_MATCH_RADIUS) -> list[str]:
    """Ids of the net's junctions nearest to ``positions`` (source map frame), those within ``radius``."""
    junctions = [(junction, x, y) for junction, kind, x, y in _junctions(net_path) if kind != "dead_end"]
    if not junctions:
        return []
    centres = np.array([(x, y) for _, x, y in junctions])
    chosen = []
    for position in positions:
        distances = np.hypot(*(centres - position).T)
        nearest = junctions[int(distances.argmin())][0]
        if distances.min() <= radius and nearest not in chosen:
            chosen.append(nearest)
    return chosen


def _junctions(net_path: Path) -> list[tuple[str, str, float, float]]:
    """(id, SUMO type, x, y) of a net's non-internal junctions, in the source map's frame (netOffset taken off)."""
    offset_x, offset_y = net_offset(net_path)
    return [(element.get("id"), element.get("type"), float(element.get("x")) - offset_x,
             float(element.get("y")) - offset_y)
            for _, element in ET.iterparse(net_path, events=("start",))
            if element.tag == "junction" and element.get("type") != "internal"]


def net_offset(net_path: Path) -> tuple[float, float]:
    """The ``location netOffset`` netconvert added to the source coordinates [m]."""
    for _, element in ET.iterparse(net_path, events=("start",)):
        if element.tag == "location":
            x, y = element.get("netOffset", "0,0").split(",")
            return float(x), float(y)
    return 0.0, 0.0


def carla_to_net(xy: np.ndarray, offset: tuple[float, float]) -> np.ndarray:
    """CARLA world (x, y) → SUMO net (x, y): flip y (CARLA is left-handed), then add the net offset."""
    xy = np.asarray(xy, dtype=float)
    return np.stack([xy[..., 0] + offset[0], -xy[..., 1] + offset[1]], axis=-1)


def junction_kinds(net_path: Path) -> dict[str, str]:
    """Junction id → SUMO type for the non-internal junctions of a net."""
    return {junction: kind for junction, kind, _, _ in _junctions(net_path)}


# --- building ---------------------------------------------------------------------------------------


def _cache_folder(cache_dir: Path | None, name: str, key: dict) -> Path:
    key = {**key, "sumo": sumo_version(), "format": 1}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]
    return Path(cache_dir or default_cache_dir()) / f"{name}-{digest}"


def _build_atomically(folder: Path, build) -> None:
    folder.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{folder.name}-", dir=folder.parent))
    try:
        build(work)
        try:
            os.rename(work, folder)
        except OSError:
            if not (folder / "town.net.xml").is_file():  # not a concurrent builder winning the race
                raise
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _run(command: list[str], what: str) -> None:
    try:
        result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as error:
        raise TownError(f"{what}: {Path(command[0]).name} failed to run: {error}") from error
    if result.returncode != 0:
        message = (result.stderr or result.stdout).strip().splitlines()[-5:]
        raise TownError(f"{what}: {Path(command[0]).name} exited {result.returncode}: {' | '.join(message)}")


def _generate(spec: TownSpec, work: Path) -> None:
    plain = work / "plain"
    command = [
        sumo_binary("netgenerate"), "--seed", str(spec.seed), "-L", str(spec.lanes), "-S", str(spec.speed_limit),
        "--no-turnarounds.except-deadend", "--plain-output-prefix", str(plain), "-o", str(work / "raw.net.xml"),
    ]
    if spec.mixed_lanes:
        command.append("--random-lanenumber")
    if spec.layout == "grid":
        command += [
            "--grid", "--grid.number", str(spec.size), "--grid.length", str(spec.block_length),
            "--grid.attach-length", str(0.6 * spec.block_length),
        ]
    else:
        command += [
            "--rand", "--rand.iterations", str(spec.size), "--rand.min-distance", str(0.5 * spec.block_length),
            "--rand.max-distance", str(spec.block_length), "--rand.min-angle", "50",
        ]
    _run(command, f"generating a {spec.layout} town (seed {spec.seed})")
    rng = np.random.default_rng(spec.seed)
    nodes = ET.parse(f"{plain}.nod.xml")
    edges = ET.parse(f"{plain}.edg.xml")
    _rewrite(spec, nodes.getroot(), edges.getroot(), rng)
    nodes.write(work / "town.nod.xml")
    edges.write(work / "town.edg.xml")
    # The plain .con.xml is dropped on purpose: its lane indices predate the sidewalks (sumo.md A1).
    _run(
        [
            sumo_binary("netconvert"), "-n", str(work / "town.nod.xml"), "-e", str(work / "town.edg.xml"),
            "--sidewalks.guess", "--crossings.guess", "--no-turnarounds.except-deadend",
            "--junctions.corner-detail", "5", "--default.junctions.radius", "8",
            "--default.lanewidth", str(spec.lane_width), "--no-warnings", "-o", str(work / "town.net.xml"),
        ],
        "converting the generated town",
    )


def _rewrite(spec: TownSpec, nodes: ET.Element, edges: ET.Element, rng: np.random.Generator) -> None:
    position = {n.get("id"): np.array([float(n.get("x")), float(n.get("y"))]) for n in nodes.iter("node")}
    neighbours: dict[str, set[str]] = {node: set() for node in position}
    for edge in edges.iter("edge"):
        neighbours[edge.get("from")].add(edge.get("to"))
        neighbours[edge.get("to")].add(edge.get("from"))

    if spec.jitter > 0:
        for node in nodes.iter("node"):
            shift = rng.uniform(-spec.jitter, spec.jitter, size=2)
            position[node.get("id")] = position[node.get("id")] + shift
            node.set("x", f"{position[node.get('id')][0]:.2f}")
            node.set("y", f"{position[node.get('id')][1]:.2f}")

    inner = sorted(node for node, near in neighbours.items() if len(near) >= 3)
    weights = np.asarray(spec.junction_weights, dtype=float)
    kinds = [k for k, w in zip(JUNCTION_KINDS, weights) if w > 0]
    deal = list(rng.permutation(kinds))  # every kind once before any repeats
    while len(deal) < len(inner):
        deal.append(rng.choice(JUNCTION_KINDS, p=weights / weights.sum()))
    order = rng.permutation(len(inner))
    kind_of = {inner[i]: str(deal[k]) for k, i in enumerate(order)}
    for node in nodes.iter("node"):
        node_id = node.get("id")
        if node_id in kind_of:
            node.set("type", kind_of[node_id])
        elif len(neighbours[node_id]) == 2:
            node.set("type", "priority")
        node.attrib.pop("tl", None)
    for tl in list(nodes.iter("tlLogic")):
        nodes.remove(tl)

    # Bend whole roads: both directions of a road get the same arc, so they stay side by side.
    bends: dict[frozenset[str], float] = {}
    for edge in edges.iter("edge"):
        road = frozenset((edge.get("from"), edge.get("to")))
        if road not in bends:
            bends[road] = rng.uniform(0.1, 0.2) * rng.choice([-1, 1]) if rng.random() < spec.curved_fraction else 0.0
        start, end = position[edge.get("from")], position[edge.get("to")]
        bulge = bends[road] * (1 if edge.get("from") < edge.get("to") else -1)
        edge.attrib.pop("shape", None)
        if bulge != 0.0:
            edge.set("shape", _arc_shape(start, end, bulge))


def _arc_shape(start: np.ndarray, end: np.ndarray, bulge: float) -> str:
    """A sine-shaped bulge of ``bulge`` × length to the left of start→end, 12 points."""
    chord = end - start
    length = float(np.linalg.norm(chord))
    normal = np.array([-chord[1], chord[0]]) / length
    t = np.linspace(0.0, 1.0, 12)
    points = start + np.outer(t, chord) + np.outer(bulge * length * np.sin(math.pi * t), normal)
    return " ".join(f"{x:.2f},{y:.2f}" for x, y in points)
