"""The baselines table: one row per evaluate file, the Leaderboard pooled, failures by what caused them."""

from __future__ import annotations

import json

from benchmarks.baselines_table import table
from common.route_workers import failed_record
from common.sim.metrics import record_to_dict


def record(success: int, km: float, vehicle: int = 0, ended_by: str = "completed") -> dict:
    return {**record_to_dict(failed_record(0, "")), "success": success, "km_driven": km, "collisions_vehicle": vehicle,
            "ended_by": ended_by, "route_completion": 100.0, "driving_score": 100.0 if success else 60.0,
            "infraction_penalty": 1.0 if success else 0.6}


def test_rows_per_file_and_the_leaderboard_pooled(tmp_path):
    (tmp_path / "leaderboard_testing_control.json").write_text(json.dumps({"routes": [record(1, 1.0)]}))
    (tmp_path / "leaderboard_training_control.json").write_text(
        json.dumps({"routes": [record(0, 3.0, vehicle=2), record(0, 0.0, ended_by="failed")]}))
    rows = table(tmp_path).splitlines()[2:]
    assert [row.split(" | ")[0] for row in rows] == [
        "| Leaderboard testing (26)", "| Leaderboard training (50)", "| Leaderboard all (76)"]
    pooled = rows[-1].split(" | ")
    # 1 of 3 routes passed; 2 vehicle collisions over 4 km
    assert pooled[2] == "33" and pooled[8] == "0.50" and pooled[-1] == "vehicle collision 1, failed 1 |"


def test_rows_for_the_tags_asked_for(tmp_path):
    for tag in ("mode", "sampled", "control"):
        (tmp_path / f"procedural_eval_{tag}.json").write_text(json.dumps({"routes": [record(1, 1.0)]}))
    rows = table(tmp_path, ("sampled", "mode")).splitlines()[2:]
    assert [row.split(" | ")[:2] for row in rows] == [["| procedural_eval (24)", "sampled"],
                                                       ["| procedural_eval (24)", "mode"]]


def test_repetitions_give_mean_and_spread(tmp_path):
    routes = [{**record(success, 1.0), "repetition": repetition}
              for repetition, success in ((0, 1), (1, 0), (2, 1))]
    (tmp_path / "nocrash_dense_Town01_mode.json").write_text(json.dumps({"routes": routes}))
    (row,) = table(tmp_path, ("mode",)).splitlines()[2:]
    # SR per repetition 100, 0, 100: mean 67, sample std 58
    assert row.split(" | ")[2] == "67±58"
