"""Zenoh key expressions, one function each, all under ``planrl/<run>/`` (DESIGN.md §5).

No key string is written anywhere else, so two services of one run cannot disagree about a key, and two
runs sharing a router never see each other's data.

    planrl/<run>/rollout/<actor>          rollout segments, one key per actor (experience, BLOCK)
    planrl/<run>/weights                  Weights broadcast after every update (DROP)
    planrl/<run>/weights/latest           queryable: the newest Weights, for actors that just started
    planrl/<run>/checkpoint/<step>        CheckpointAnnouncement
    planrl/<run>/checkpoints              queryable: every checkpoint the learner still keeps
    planrl/<run>/eval/<step>              EvaluationResult
    planrl/<run>/results                  queryable: all results; ?step=<n> one checkpoint's; ?best
    planrl/<run>/claim                    queryable of a lead evaluator: RouteClaims (claim_selector)
    planrl/<run>/route/<evaluator>        RouteScore of a claimed route, from the evaluator that drove it
    planrl/<run>/heartbeat/<service>/<id> Heartbeat
    planrl/<run>/alive/<service>/<id>     liveliness token of each running service
"""

from __future__ import annotations

import re

ROOT = "planrl"
_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")


def check_name(kind: str, name: str) -> str:
    """``name`` if it is one key chunk (letters, digits, _ . -); a ValueError saying what to fix otherwise."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"{kind} {name!r}: use letters, digits, '_', '.' or '-' only (it becomes a zenoh key chunk)")
    return name


def _run(run: str) -> str:
    return f"{ROOT}/{check_name('run name', run)}"


def rollout(run: str, actor: str) -> str:
    return f"{_run(run)}/rollout/{check_name('actor id', actor)}"


def rollouts(run: str) -> str:
    """Every actor's segments."""
    return f"{_run(run)}/rollout/*"


def weights(run: str) -> str:
    return f"{_run(run)}/weights"


def weights_latest(run: str) -> str:
    return f"{_run(run)}/weights/latest"


def checkpoint(run: str, step: int) -> str:
    return f"{_run(run)}/checkpoint/{int(step)}"


def checkpoint_announcements(run: str) -> str:
    return f"{_run(run)}/checkpoint/*"


def checkpoints_query(run: str) -> str:
    return f"{_run(run)}/checkpoints"


def evaluation(run: str, step: int) -> str:
    return f"{_run(run)}/eval/{int(step)}"


def evaluations(run: str) -> str:
    return f"{_run(run)}/eval/*"


def results_query(run: str) -> str:
    return f"{_run(run)}/results"


def route_claims(run: str) -> str:
    return f"{_run(run)}/claim"


def claim_selector(run: str, evaluator: str, routes: int, suite_tag: str) -> str:
    """A helper's ask for ``routes`` routes of the suite with ``suite_tag``, from any lead evaluator."""
    return f"{route_claims(run)}?evaluator={check_name('evaluator id', evaluator)};routes={int(routes)};suite={suite_tag}"


def route_score(run: str, evaluator: str) -> str:
    return f"{_run(run)}/route/{check_name('evaluator id', evaluator)}"


def route_scores(run: str) -> str:
    return f"{_run(run)}/route/*"


def heartbeat(run: str, service: str, instance: str) -> str:
    return f"{_run(run)}/heartbeat/{check_name('service', service)}/{check_name('instance id', instance)}"


def heartbeats(run: str) -> str:
    return f"{_run(run)}/heartbeat/**"


def service_heartbeats(run: str, service: str) -> str:
    """Every instance's heartbeat of one service."""
    return f"{_run(run)}/heartbeat/{check_name('service', service)}/*"


def alive(run: str, service: str, instance: str) -> str:
    return f"{_run(run)}/alive/{check_name('service', service)}/{check_name('instance id', instance)}"


def alive_all(run: str, service: str) -> str:
    """Liveliness tokens of every instance of ``service``."""
    return f"{_run(run)}/alive/{check_name('service', service)}/*"


def alive_everything(run: str) -> str:
    """Liveliness tokens of every service of the run."""
    return f"{_run(run)}/alive/**"


def instance_of(key: str) -> str:
    """The last chunk of a key: the actor or instance id of a rollout, heartbeat or liveliness key."""
    return str(key).rsplit("/", 1)[-1]
