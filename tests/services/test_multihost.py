"""Across machines: a router and the learner in one network namespace, one actor in each of two others,
linked only by veth pairs, so the data crosses real (virtual) links instead of loopback."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess

import pytest

from tests.services.conftest import TINY_PPO, TOY_ENV, wait_until

PORT = 7447  # each namespace has its own ports: no clash with anything on the host


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def namespaces():
    """{"hub": ..., "east": ..., "west": ...}: hub reaches east on 10.77.1.0/24 and west on 10.77.2.0/24."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2 (ip netns)")
    tag = f"p{os.getpid() % 100000}"
    names = {role: f"planrl-{tag}-{role}" for role in ("hub", "east", "west")}
    try:
        for name in names.values():
            ip("netns", "add", name)
            ip("-n", name, "link", "set", "lo", "up")
        for index, role in ((1, "east"), (2, "west")):
            hub_end, far_end = f"{tag}h{index}", f"{tag}f{index}"
            ip("link", "add", hub_end, "netns", names["hub"], "type", "veth", "peer", "name", far_end,
               "netns", names[role])
            ip("-n", names["hub"], "addr", "add", f"10.77.{index}.1/24", "dev", hub_end)
            ip("-n", names[role], "addr", "add", f"10.77.{index}.2/24", "dev", far_end)
            ip("-n", names["hub"], "link", "set", hub_end, "up")
            ip("-n", names[role], "link", "set", far_end, "up")
    except subprocess.CalledProcessError as error:
        for name in names.values():
            subprocess.run(["ip", "netns", "del", name], capture_output=True)
        pytest.skip(f"cannot make network namespaces here: {error.stderr.strip() or error}")
    yield names
    for name in names.values():
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


@pytest.mark.slow
def test_actors_in_other_namespaces_train_the_learner(services, namespaces, tmp_path):
    def inside(role: str) -> list[str]:
        return ["ip", "netns", "exec", namespaces[role]]

    east, west = f"tcp/10.77.1.1:{PORT}", f"tcp/10.77.2.1:{PORT}"
    services.start("router", ["router", "--listen", east, "--listen", west], prefix=inside("hub"))
    learner = services.start(
        "learner",
        ["learner", "--run", "hosts", "--mode", "client", "--connect", east,
         *[a for s in (f'env_id="{TOY_ENV}"', f'run_dir="{tmp_path / "run"}"', "total_steps=1024", *TINY_PPO)
           for a in ("--set", s)]],
        prefix=inside("hub"),
    )
    for name, role, endpoint in (("actor-east", "east", east), ("actor-west", "west", west)):
        services.start(
            name,
            ["actor", "--run", "hosts", "--mode", "client", "--connect", endpoint,
             *[a for s in (f'actor_id="{name}"', f'env_id="{TOY_ENV}"', "in_process=true", "segment_length=32")
               for a in ("--set", s)]],
            prefix=inside(role),
        )
    wait_until(lambda: learner.poll() is not None, 120, "the learner to spend its 1024-step budget", services.logs)
    log = services.log("learner")
    assert learner.returncode == 0, services.logs()
    assert re.search(r"actors 2 ", log), "the learner never saw both actors alive"
    by_actor = json.loads(log.rsplit("steps kept by actor: ", 1)[1].splitlines()[0])
    assert by_actor.get("actor-east", 0) > 0 and by_actor.get("actor-west", 0) > 0, by_actor
