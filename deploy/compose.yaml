# PlanRL on one or several machines: a zenoh router, the learner, N actors and the evaluator.
#   docker compose -f deploy/compose.yaml up --build --scale actor=4
# Actors on other machines connect to this machine's router (port 7447): see deploy/README.md.
name: planrl

x-planrl-service: &planrl-service
  image: planrl:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  volumes:
    - checkpoints:/data
  depends_on:
    - router
  restart: unless-stopped
  stop_grace_period: 30s

services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    configs:
      - source: zenoh-router
        target: /etc/zenoh/router.json5
    ports:
      - "7447:7447"
    restart: unless-stopped

  learner:
    <<: *planrl-service
    command: ["planrl", "learner", "--config", "/etc/planrl/learner.toml"]
    configs:
      - source: learner
        target: /etc/planrl/learner.toml
    # The learner takes the machine's GPU (its device "auto" picks CUDA when it sees one); on a machine
    # without an NVIDIA GPU and its container toolkit, delete this block and it trains on the CPU.
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

  actor:
    <<: *planrl-service
    command: ["planrl", "actor", "--config", "/etc/planrl/actor.toml"]
    configs:
      - source: actor
        target: /etc/planrl/actor.toml
    deploy:
      replicas: 2

  evaluator:
    <<: *planrl-service
    command: ["planrl", "evaluator", "--config", "/etc/planrl/evaluator.toml"]
    configs:
      - source: evaluator
        target: /etc/planrl/evaluator.toml

configs:
  zenoh-router:
    file: ./zenoh-router.json5
  learner:
    file: ./learner.toml
  actor:
    file: ./actor.toml
  evaluator:
    file: ./evaluator.toml

volumes:
  checkpoints: {}
