"""Real zenoh sessions on 127.0.0.1 in separate processes: pub/sub with the stream QoS, a queryable for the
latest weights, liveliness, and the config switches."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common.config import ConfigError
from common.wire import keys
from common.wire.codec import decode, encode
from common.wire.schema import Weights
from common.wire.session import WireConfig, declare_publisher, free_tcp_endpoint, open_session, zenoh_settings

# The listening side: answers weight queries, counts the rollouts it decodes, holds a liveliness token.
LEARNER_SIDE = r"""
import sys, threading, numpy as np
from common.wire import keys
from common.wire.codec import decode, encode
from common.wire.schema import Rollout, Weights, WireError
from common.wire.session import WireConfig, open_session
config = WireConfig(run="t", listen=(sys.argv[1],))
got, bad, done = [], [], threading.Event()
def on_rollout(sample):
    try:
        got.append(decode(sample.payload.to_bytes(), Rollout).sequence)
    except WireError:
        bad.append(1)
    if len(got) + len(bad) >= int(sys.argv[2]):
        done.set()
weights = encode(Weights(version=7, arrays={"w": np.arange(4, dtype=np.float32)}, policy={"head_hidden": 8}))
with open_session(config) as session:
    sub = session.declare_subscriber(keys.rollouts("t"), on_rollout)
    qa = session.declare_queryable(keys.weights_latest("t"), lambda q: q.reply(q.key_expr, weights), complete=True)
    token = session.liveliness().declare_token(keys.alive("t", "learner", "learner"))
    print("ready", flush=True)
    done.wait(30)
    print(f"got {got} bad {len(bad)}", flush=True)
"""


def wait_for_liveliness(session: zenoh.Session, key: str, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(reply.ok for reply in session.liveliness().get(key, timeout=1.0)):
            return
    raise AssertionError(f"no liveliness token on {key} within {timeout} s")


def test_rollouts_reach_another_process_and_weights_are_queryable(make_rollout):
    endpoint = free_tcp_endpoint()
    count = 20
    child = subprocess.Popen(
        [sys.executable, "-c", LEARNER_SIDE, endpoint, str(count + 1)],
        stdout=subprocess.PIPE, text=True, cwd=Path(__file__).parents[2],
    )
    try:
        with open_session(WireConfig(run="t", connect=(endpoint,))) as session:
            wait_for_liveliness(session, keys.alive_all("t", "learner"))
            replies = [r.ok.payload.to_bytes() for r in session.get(keys.weights_latest("t"), timeout=5.0) if r.ok]
            assert len(replies) == 1
            weights = decode(replies[0], Weights)
            assert weights.version == 7 and np.array_equal(weights.arrays["w"], np.arange(4, dtype=np.float32))
            publisher = declare_publisher(session, keys.rollout("t", "actor-0"), "experience")
            for sequence in range(count):
                publisher.put(encode(make_rollout(steps=4, sequence=sequence)))
            publisher.put(b"\x93garbage")  # a broken message is counted, not fatal
            out, _ = child.communicate(timeout=30)
        assert f"got {list(range(count))} bad 1" in out, out
        assert child.returncode == 0
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()


def test_config_builds_zenoh_settings_and_rejects_mistakes(tmp_path):
    settings = zenoh_settings(WireConfig(connect=("tcp/127.0.0.1:7447",)))
    assert settings["scouting"]["multicast"]["enabled"] is False
    assert settings["connect"]["retry"] == {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
    assert settings["listen"]["endpoints"] == []
    assert settings["transport"]["shared_memory"]["enabled"] is False
    zenoh.Config.from_json5(json.dumps(settings))
    auth = zenoh_settings(WireConfig(auth_user="actor", auth_password="secret"))
    assert auth["transport"]["auth"]["usrpwd"] == {"user": "actor", "password": "secret"}
    for pem in ("ca.pem", "cert.pem", "key.pem"):
        (tmp_path / pem).write_text("-")
    tls = zenoh_settings(
        WireConfig(
            listen=("tls/0.0.0.0:7447",),
            tls_root_ca=str(tmp_path / "ca.pem"),
            tls_certificate=str(tmp_path / "cert.pem"),
            tls_private_key=str(tmp_path / "key.pem"),
            tls_mutual=True,
        )
    )["transport"]["link"]["tls"]
    assert tls["listen_certificate"].endswith("cert.pem") and tls["connect_private_key"].endswith("key.pem")
    assert tls["enable_mtls"] is True
    with pytest.raises(ConfigError, match="run"):
        WireConfig(run="a/b")
    with pytest.raises(ConfigError, match="tls_root_ca"):
        WireConfig(connect=("tls/learner:7447",))
    with pytest.raises(ConfigError, match="set both"):
        WireConfig(auth_user="actor")
    with pytest.raises(ConfigError, match="needs at least one"):
        WireConfig(mode="client")
    with pytest.raises(ConfigError, match="does not exist"):
        WireConfig(zenoh_config_file=str(tmp_path / "missing.json5"))
    (tmp_path / "z.json5").write_text('{mode: "peer", scouting: {multicast: {enabled: false}}}')
    with pytest.raises(ConfigError, match="remove connect"):
        WireConfig(zenoh_config_file=str(tmp_path / "z.json5"), connect=("tcp/x:1",))
    with open_session(WireConfig(zenoh_config_file=str(tmp_path / "z.json5"))) as session:
        assert session.zid()


def test_keys_live_under_the_run_and_refuse_bad_names():
    assert keys.rollout("r1", "actor-3") == "planrl/r1/rollout/actor-3"
    assert keys.checkpoint("r1", 4096) == "planrl/r1/checkpoint/4096"
    assert keys.alive_all("r1", "actor") == "planrl/r1/alive/actor/*"
    assert keys.instance_of(keys.alive("r1", "actor", "a7")) == "a7"
    with pytest.raises(ValueError, match="actor id"):
        keys.rollout("r1", "a/b")
    with pytest.raises(ValueError, match="run name"):
        keys.weights("**")
