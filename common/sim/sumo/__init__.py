"""SUMO's implementation of the world seam (``common.sim.backend``): everything that knows SUMO lives here.

``world`` runs a town through libsumo (one simulation per process) and ``world_ego`` keeps one ego of
it; ``ego_vehicle`` is the ego as SUMO sees it (a vehicle placed each step where our ego model put
it); ``traffic`` and ``walkers`` are the NPCs; ``perception`` reads agents, lights and stop signs into
``Snapshot``s; ``towns`` builds or imports the nets (procedural grids, CARLA's OpenDRIVE maps through
``opendrive`` and netconvert) and ``road_map`` reads a net into the neutral ``RoadMap``; ``town_index``
holds a town's lane graph and stop lines; ``world_config`` is its settings. Importing this package loads
nothing of SUMO's: its modules do, when imported.
"""
