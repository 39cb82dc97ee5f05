"""The ``planrl up`` display over a real router: spoofed heartbeats stay off the bar, a resumed run's rate
counts from the resumed step, and paused actors are named."""

from __future__ import annotations

import io
import re
import time

from common.wire import keys
from common.wire.codec import encode
from common.wire.schema import Heartbeat
from common.wire.session import WireConfig, open_session
from services.progress import Progress
from tests.services.conftest import wait_until

RUN = "display"


def learner_beat(**status) -> bytes:
    return encode(Heartbeat("learner", "learner", time.time(), {"phase": "collecting", "actors": 0, **status}))


def test_the_display_shows_only_sane_heartbeats_of_live_services(services, endpoint):
    services.start("router", ["router", "--listen", endpoint])
    wire = WireConfig(run=RUN, mode="client", connect=(endpoint,), client_wait_s=30.0)
    stream = io.StringIO()
    progress = Progress(1_000_000, stream=stream)
    with open_session(wire) as display, open_session(wire) as other:
        alive = display.liveliness().declare_subscriber(keys.alive_everything(RUN), progress.on_alive, history=True)
        beats = display.declare_subscriber(keys.heartbeats(RUN), progress.on_sample)
        key = keys.heartbeat(RUN, "learner", "learner")
        # No learner holds a token: a heartbeat claiming to be one is refused.
        # Until the subscription reaches the router, puts go nowhere: repeat the first one.
        wait_until(lambda: other.put(key, learner_beat(version=424242, env_steps=500_000, actors=99))
                   or progress.rejected >= 1, 10, "the spoofed heartbeat to be refused")
        time.sleep(0.2)
        progress.rejected = 0
        token = other.liveliness().declare_token(keys.alive(RUN, "learner", "learner"))
        wait_until(lambda: "learner/learner" in progress.alive, 10, "the learner's token")
        # A token, but more actors than hold tokens, or more versions than env steps: refused too.
        other.put(key, learner_beat(version=3, env_steps=400_000, actors=99))
        other.put(key, learner_beat(version=424242, env_steps=400_000))
        other.put(keys.heartbeat(RUN, "actor", "learner"), learner_beat(version=3, env_steps=400_000))
        wait_until(lambda: progress.rejected >= 3, 10, "three more refusals")
        assert "learner/learner" not in progress.latest
        # A resumed learner at 400 000 steps making 17 steps per second: the rate is 17, not 400 000.
        actor_token = other.liveliness().declare_token(keys.alive(RUN, "actor", "actor-0"))
        wait_until(lambda: "actor/actor-0" in progress.alive, 10, "the actor's token")
        other.put(key, learner_beat(version=3, env_steps=400_000, actors=1))
        wait_until(lambda: "learner/learner" in progress.latest, 10, "the learner's heartbeat")
        progress.render()
        time.sleep(1.0)
        other.put(keys.heartbeat(RUN, "actor", "actor-0"),
                  encode(Heartbeat("actor", "actor-0", time.time(), {"waiting_for_weights": 1})))
        other.put(key, learner_beat(version=3, env_steps=400_017, actors=1))
        wait_until(lambda: progress.latest["learner/learner"].status["env_steps"] == 400_017
                   and "actor/actor-0" in progress.latest, 10, "the next heartbeats")
        progress.render()
        shown = progress.bar.format_meter(**progress.bar.format_dict)
        actor_token.undeclare()
        token.undeclare()
        beats.undeclare()
        alive.undeclare()
    progress.close()
    rate = float(re.search(r"([\d.]+)step/s", shown).group(1))
    assert 5 < rate < 40, shown
    assert "waiting for weights=1" in shown, shown


def test_results_name_what_each_evaluator_is_scoring(services, endpoint):
    import threading

    from services.results import scoring_lines

    services.start("router", ["router", "--listen", endpoint])
    wire = WireConfig(run=RUN, mode="client", connect=(endpoint,), client_wait_s=30.0)
    with open_session(wire) as asker, open_session(wire) as evaluators:
        beating = threading.Event()

        def beat() -> None:  # two evaluators, one mid-checkpoint, as the evaluator's heartbeats say it
            while not beating.wait(0.2):
                for instance, status in (("eval-a", {"idle": 0, "evaluated": 3, "scoring_step": 40960,
                                                     "routes_total": 24, "routes_done": 7, "acting": "sampled"}),
                                         ("eval-b", {"idle": 1, "evaluated": 5})):
                    evaluators.put(keys.heartbeat(RUN, "evaluator", instance),
                                   encode(Heartbeat("evaluator", instance, time.time(), status)))

        thread = threading.Thread(target=beat, daemon=True)
        thread.start()
        try:
            lines = wait_until(lambda: (found := scoring_lines(asker, RUN, 1.0)) and len(found) == 2 and found, 20,
                               "both evaluators' heartbeats")
        finally:
            beating.set()
            thread.join()
    assert lines == ["evaluator eval-a: scoring step 40960 (sampled), 7 of 24 routes",
                     "evaluator eval-b: idle, 5 checkpoints scored"]


def test_the_line_says_the_pace_the_time_left_and_what_the_evaluator_does():
    from services.progress import evaluator_doing, rate_and_eta

    assert rate_and_eta(8_120, 10.0, 812_000) == "812 steps/s, 16:40 left"
    assert rate_and_eta(0, 10.0, 1000) == "? steps/s"
    assert evaluator_doing({"idle": 1, "evaluated": 3}) == "idle"
    scoring = {"idle": 0, "scoring_step": 40960, "acting": "mode", "routes_done": 5, "routes_total": 24}
    assert evaluator_doing(scoring) == "scoring step 40960 mode 5/24 routes"


def test_off_a_terminal_a_line_per_version_says_the_pace(capsys):
    progress = Progress(1_000_000)
    assert not progress.interactive
    progress.latest["learner/learner"] = Heartbeat("learner", "learner", time.time(),
                                                   {"version": 3, "env_steps": 4096, "pending_steps": 0})
    progress.render()
    progress.latest["evaluator/evaluator"] = Heartbeat("evaluator", "evaluator", time.time(), {"idle": 1})
    progress.latest["learner/learner"] = Heartbeat("learner", "learner", time.time(),
                                                   {"version": 4, "env_steps": 8192, "pending_steps": 0,
                                                    "episode_return": 12.5, "reward_per_step": 0.4567})
    progress.render()
    progress.close()
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[0].startswith("env steps 4096/1000000  ? steps/s"), lines
    assert re.match(r"env steps 8192/1000000  \d+ steps/s, [\d:]+ left  .*eval idle", lines[1]), lines
    assert "ret 12.50  r/step 0.457" in lines[1], lines
