"""The access control of deploy/README.md on a real router: an actor may send experience and read weights,
and nothing else; the learner is not limited inside its run."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import zenoh

from common.wire import keys
from common.wire.session import WireConfig, free_tcp_endpoint, open_session

README = Path(__file__).resolve().parents[2] / "deploy" / "README.md"
RUN = "default"


def readme_access_control() -> dict:
    block = re.search(r"```json5\n(access_control: \{.*?\n\},)\n```", README.read_text(), re.S).group(1)
    return json.loads(zenoh.Config.from_json5("{" + block + "}").get_json("access_control"))


def test_the_documented_acl_lets_actors_send_experience_and_read_weights_only(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("learner:l-secret\nactor:a-secret\n")
    endpoint = free_tcp_endpoint()
    router_settings = {"mode": "router", "listen": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}},
                       "transport": {"auth": {"usrpwd": {"dictionary_file": str(users)}}},
                       "access_control": readme_access_control()}

    def client(user: str, password: str) -> zenoh.Session:
        return open_session(WireConfig(run=RUN, mode="client", connect=(endpoint,), auth_user=user,
                                       auth_password=password, client_wait_s=10.0))

    got: dict[str, list[tuple[str, bytes]]] = {"learner": [], "actor": []}
    with zenoh.open(zenoh.Config.from_json5(json.dumps(router_settings))), \
            client("learner", "l-secret") as learner, client("actor", "a-secret") as actor:
        learner.declare_subscriber(f"planrl/{RUN}/**",
                                   lambda s: got["learner"].append((str(s.key_expr), s.payload.to_bytes())))
        learner.declare_queryable(keys.weights_latest(RUN), lambda q: q.reply(q.key_expr, b"latest"), complete=True)
        token = learner.liveliness().declare_token(keys.alive(RUN, "learner", "learner"))
        for key in (keys.weights(RUN), keys.heartbeats(RUN)):
            actor.declare_subscriber(key, lambda s: got["actor"].append((str(s.key_expr), s.payload.to_bytes())))
        learners: list[str] = []
        actor.liveliness().declare_subscriber(keys.alive_all(RUN, "learner"), lambda s: learners.append(str(s.key_expr)),
                                              history=True)
        time.sleep(1.0)  # declarations reach the router
        allowed = [keys.rollout(RUN, "actor-0"), keys.heartbeat(RUN, "actor", "actor-0")]
        denied = [keys.weights(RUN), keys.heartbeat(RUN, "learner", "learner"), keys.checkpoint(RUN, 5),
                  "planrl/other-run/rollout/actor-0"]
        for key in allowed + denied:
            actor.put(key, b"from the actor")
        learner.put(keys.weights(RUN), b"weights")
        learner.put(keys.heartbeat(RUN, "learner", "learner"), b"learner beat")
        replies = [r.ok.payload.to_bytes() for r in actor.get(keys.weights_latest(RUN), timeout=5.0) if r.ok]
        time.sleep(1.0)
        token.undeclare()
    from_actor = {key for key, payload in got["learner"] if payload == b"from the actor"}
    assert from_actor == set(allowed)
    assert (keys.weights(RUN), b"weights") in got["actor"] and replies == [b"latest"]
    assert not any(payload == b"learner beat" for _, payload in got["actor"]), "actors read only the weights"
    assert set(learners) == {keys.alive(RUN, "learner", "learner")}
