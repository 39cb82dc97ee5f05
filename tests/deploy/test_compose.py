"""The compose file is valid as far as can be checked without docker: its services, images, build
files, volumes and named configs exist, and every config file it mounts loads as its service's settings."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
import zenoh

from common.config import load
from common.wire.session import WireConfig
from services.actor.main import ActorConfig
from services.evaluator.main import EvaluatorConfig
from services.learner.main import LearnerConfig

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
SERVICE_CONFIGS = {"learner": LearnerConfig, "actor": ActorConfig, "evaluator": EvaluatorConfig}


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((DEPLOY / "compose.yaml").read_text())


def test_services_images_and_build(compose):
    services = compose["services"]
    assert set(services) == {"router", "learner", "actor", "evaluator"}
    assert services["router"]["image"].startswith("eclipse/zenoh:")
    assert "7447:7447" in services["router"]["ports"]
    for name in SERVICE_CONFIGS:
        service = services[name]
        assert service["image"] == "planrl:latest"
        build = service["build"]
        assert (DEPLOY / build["context"] / build["dockerfile"]).is_file()
        assert service["command"][:2] == ["planrl", name]
        assert "router" in service["depends_on"]
    # Actors scale: no fixed name or host port that two replicas would fight over.
    assert "container_name" not in services["actor"] and "ports" not in services["actor"]
    assert services["actor"]["deploy"]["replicas"] >= 1


def test_volumes_and_named_configs_exist(compose):
    declared_volumes = set(compose["volumes"])
    for name, service in compose["services"].items():
        for volume in service.get("volumes", []):
            assert volume.split(":", 1)[0] in declared_volumes, f"{name}: undeclared volume {volume}"
        for config in service.get("configs", []):
            assert config["source"] in compose["configs"], f"{name}: undeclared config {config['source']}"
    for config in compose["configs"].values():
        assert (DEPLOY / config["file"]).is_file(), f"missing {config['file']}"
    for name in SERVICE_CONFIGS:  # the learner writes checkpoints where the evaluator reads them
        assert "checkpoints:/data" in compose["services"][name]["volumes"]


def test_config_files_load_and_point_at_the_router(compose):
    router_file = compose["configs"]["zenoh-router"]["file"]
    router = zenoh.Config.from_file(str(DEPLOY / router_file))
    assert router.get_json("mode") == '"router"'
    assert "tcp/0.0.0.0:7447" in router.get_json("listen/endpoints")
    for name, cls in SERVICE_CONFIGS.items():
        (mount,) = compose["services"][name]["configs"]
        assert compose["services"][name]["command"][-1] == mount["target"]
        config = load(cls, DEPLOY / compose["configs"][mount["source"]]["file"])
        assert isinstance(config.wire, WireConfig)
        assert config.wire.mode == "client" and config.wire.connect == ("tcp/router:7447",)
    learner = load(LearnerConfig, DEPLOY / "learner.toml")
    evaluator = load(EvaluatorConfig, DEPLOY / "evaluator.toml")
    assert Path(evaluator.results_dir).is_relative_to(Path(learner.run_dir).parent), "results off the shared volume"


def test_the_learner_reserves_a_gpu_and_no_other_service_does(compose):
    services = compose["services"]
    devices = services["learner"]["deploy"]["resources"]["reservations"]["devices"]
    assert devices == [{"driver": "nvidia", "count": 1, "capabilities": ["gpu"]}]
    assert all("resources" not in services[name].get("deploy", {}) for name in services if name != "learner")
