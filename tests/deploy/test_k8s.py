"""The Kubernetes manifests in deploy/k8s: valid against the Kubernetes schemas (offline), and
consistent with the code: every command is a real planrl sub-command whose own parser takes its
options, every mounted config is a verbatim copy of deploy/<file> and loads as its service's settings,
and the objects refer to each other by names and labels that exist."""

from __future__ import annotations

import argparse
from pathlib import Path

import kubernetes_validate
import pytest
import yaml

from common.config import load
from services.actor.main import ActorConfig
from services.cli import COMMANDS
from services.evaluator.main import EvaluatorConfig
from services.learner.main import LearnerConfig
from services.lifecycle import add_service_arguments, load_service_config

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
K8S = DEPLOY / "k8s"
SERVICE_CONFIGS = {"learner": LearnerConfig, "actor": ActorConfig, "evaluator": EvaluatorConfig}
KUBERNETES_VERSION = "1.30.0"


@pytest.fixture(scope="module")
def objects() -> list[dict]:
    kustomization = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    found = []
    for name in kustomization["resources"]:
        found += [item for item in yaml.safe_load_all((K8S / name).read_text()) if item]
    return found


def by_kind(objects: list[dict], kind: str) -> dict[str, dict]:
    return {item["metadata"]["name"]: item for item in objects if item["kind"] == kind}


def containers(objects: list[dict]) -> dict[str, dict]:
    return {name: deployment["spec"]["template"]["spec"]["containers"][0]
            for name, deployment in by_kind(objects, "Deployment").items()}


def test_kustomization_lists_every_manifest():
    kustomization = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    manifests = {path.name for path in K8S.glob("*.yaml")} - {"kustomization.yaml"}
    assert sorted(kustomization["resources"]) == sorted(manifests)
    assert kustomization["namespace"] == "planrl"


def test_manifests_are_valid_kubernetes_objects(objects):
    assert {item["kind"] for item in objects} == {"Namespace", "ConfigMap", "Deployment", "Service",
                                                  "PersistentVolumeClaim"}
    for item in objects:
        kubernetes_validate.validate(item, KUBERNETES_VERSION, strict=True)


def test_the_validator_rejects_a_broken_deployment(objects):
    broken = by_kind(objects, "Deployment")["actor"]
    broken = {**broken, "spec": {**broken["spec"], "replicas": "two"}}
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(broken, KUBERNETES_VERSION, strict=True)


def test_selectors_match_their_pods(objects):
    for name, deployment in by_kind(objects, "Deployment").items():
        labels = deployment["spec"]["template"]["metadata"]["labels"]
        assert deployment["spec"]["selector"]["matchLabels"].items() <= labels.items(), name
    pods = [d["spec"]["template"]["metadata"]["labels"] for d in by_kind(objects, "Deployment").values()]
    router = by_kind(objects, "Service")["router"]
    assert sum(router["spec"]["selector"].items() <= labels.items() for labels in pods) == 1
    assert router["spec"]["ports"][0]["port"] == 7447
    learner_labels = by_kind(objects, "Deployment")["learner"]["spec"]["template"]["metadata"]["labels"]
    for reader in ("evaluator", "evaluator-helper"):  # they read the learner's volume
        affinity = by_kind(objects, "Deployment")[reader]["spec"]["template"]["spec"]["affinity"]
        (term,) = affinity["podAffinity"]["requiredDuringSchedulingIgnoredDuringExecution"]
        assert term["labelSelector"]["matchLabels"].items() <= learner_labels.items()


def test_config_map_is_a_copy_of_the_deploy_files(objects):
    (config_map,) = by_kind(objects, "ConfigMap").values()
    for name, text in config_map["data"].items():
        assert text == (DEPLOY / name).read_text(), f"deploy/k8s/configmap.yaml differs from deploy/{name}"
    assert set(config_map["data"]) == {"zenoh-router.json5", *(f"{name}.toml" for name in SERVICE_CONFIGS)}


def _mounted_files(objects: list[dict], deployment: dict) -> dict[str, Path]:
    """mountPath -> the deploy/ file behind it, for the config map's files mounted in the container."""
    (config_map,) = by_kind(objects, "ConfigMap")
    volumes = {v["name"]: v for v in deployment["spec"]["template"]["spec"]["volumes"]}
    mounted = {}
    for mount in deployment["spec"]["template"]["spec"]["containers"][0]["volumeMounts"]:
        volume = volumes[mount["name"]]
        if "configMap" in volume:
            assert volume["configMap"]["name"] == config_map
            mounted[mount["mountPath"]] = DEPLOY / mount["subPath"]
    return mounted


def service_options(name: str, argv: list[str]) -> argparse.Namespace:
    """``argv`` parsed by the options of ``planrl <name>``; ValueError names what it does not take."""
    parser = argparse.ArgumentParser(prog=f"planrl {name}", exit_on_error=False)
    add_service_arguments(parser)
    try:
        args, unknown = parser.parse_known_args(argv)
    except argparse.ArgumentError as error:
        raise ValueError(f"planrl {name}: {error}") from None
    if unknown:
        raise ValueError(f"planrl {name} does not take {unknown}")
    return args


def test_commands_are_real_planrl_commands_with_real_options(objects):
    deployments = by_kind(objects, "Deployment")
    images = {c["image"] for name, c in containers(objects).items() if name != "router"}
    assert images == {"planrl:latest"}
    assert "-t planrl:latest" in (DEPLOY / "Dockerfile").read_text()
    loaded = {}
    for name, container in containers(objects).items():
        if name == "router":
            continue
        command = container["command"]
        assert command[0] == "planrl" and command[1] in COMMANDS and command[1] in SERVICE_CONFIGS
        args = service_options(command[1], command[2:])
        mounted = _mounted_files(objects, deployments[name])
        assert str(args.config) in mounted, f"{name}: --config {args.config} is not a mounted config"
        args.config = mounted[str(args.config)]
        loaded[name] = config = load_service_config(SERVICE_CONFIGS[command[1]], args)  # real settings
        assert config.wire.mode == "client" and config.wire.connect == ("tcp/router:7447",)
    assert set(SERVICE_CONFIGS) < set(loaded)
    assert loaded["evaluator"].role == "lead" and loaded["evaluator-helper"].role == "helper"


@pytest.mark.parametrize("argv", [["--confg", "x.toml"], ["--mode", "router"], ["--config"]])
def test_a_wrong_option_would_be_caught(argv):
    with pytest.raises(ValueError, match="planrl actor"):
        service_options("actor", argv)


def test_router_runs_the_compose_image_and_config(objects):
    compose = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    router = containers(objects)["router"]
    assert router["image"] == compose["services"]["router"]["image"]
    assert router["args"][0] == "-c"
    assert _mounted_files(objects, by_kind(objects, "Deployment")["router"]) == {
        router["args"][1]: DEPLOY / "zenoh-router.json5"}


def test_learner_gets_a_gpu_and_shares_checkpoints_with_the_evaluator(objects):
    deployments = by_kind(objects, "Deployment")
    learner = containers(objects)["learner"]
    assert learner["resources"]["limits"]["nvidia.com/gpu"] == 1
    assert learner["resources"]["requests"]["nvidia.com/gpu"] == 1
    claims = by_kind(objects, "PersistentVolumeClaim")
    run_dir = Path(load(LearnerConfig, DEPLOY / "learner.toml").run_dir)
    results_dir = Path(load(EvaluatorConfig, DEPLOY / "evaluator.toml").results_dir)
    for name, path in (("learner", run_dir), ("evaluator", results_dir)):
        spec = deployments[name]["spec"]
        assert spec["replicas"] == 1 and spec["strategy"]["type"] == "Recreate"  # one writer at a time
        volumes = {v["name"]: v for v in spec["template"]["spec"]["volumes"]}
        (data,) = [m for m in containers(objects)[name]["volumeMounts"] if m["mountPath"] == "/data"]
        assert volumes[data["name"]]["persistentVolumeClaim"]["claimName"] in claims
        assert path.is_relative_to("/data")
    actor = deployments["actor"]["spec"]
    assert actor["replicas"] >= 1 and "strategy" not in actor
    cores = load(ActorConfig, DEPLOY / "actor.toml").num_envs
    assert int(containers(objects)["actor"]["resources"]["requests"]["cpu"]) == cores
