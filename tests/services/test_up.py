"""``planrl up`` on a toy task: the whole run as processes, then Ctrl-C leaves no process behind."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from tests.services.conftest import TOY_ENV, UpProcess, wait_until


def descendants(pid: int) -> set[int]:
    """Every live process whose parent chain reaches ``pid``."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if fields[0] != "Z":
                parents[int(entry.name)] = int(fields[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.slow
def test_up_trains_and_ctrl_c_leaves_no_orphans(tmp_path, endpoint):
    port = endpoint.rsplit(":", 1)[1]
    run_dir = tmp_path / "run"
    argv = [sys.executable, "-m", "services.cli", "up", "--run-dir", str(run_dir), "--env-id", TOY_ENV,
            "--actors", "1", "--envs-per-actor", "2", "--port", port, "--steps", "1000000",
            "--learner", "ppo.samples_per_update=256", "--learner", "ppo.epochs=1", "--actor", "segment_length=32",
            "--evaluator", "num_envs=1", "--episodes", "2"]
    learner_log = run_dir / "logs" / "learner.log"
    with UpProcess(argv, run_dir) as up:
        wait_until(lambda: learner_log.exists() and "version 2 " in learner_log.read_text(), 120,
                   "two updates inside planrl up", up.logs)
        # Env worker processes (spawned by the actor and the evaluator) are there too.
        processes = wait_until(lambda: (found := descendants(up.process.pid)) and len(found) >= 7 and found, 60,
                               "router, learner, actor, evaluator and their env processes", up.logs)
        out = up.interrupt()
    assert up.process.returncode == 130, out
    left = [pid for pid in processes if alive(pid)]
    assert not left, f"processes left behind: {left}"
    assert (run_dir / "checkpoints").is_dir() and (run_dir / "progress.csv").exists()
    assert os.listdir(run_dir / "checkpoints")
