# The service configs as one ConfigMap, mounted file by file (subPath) where compose.yaml mounts them.
# Each entry is a verbatim copy of deploy/<name>; tests/deploy/test_k8s.py fails when they drift apart.
apiVersion: v1
kind: ConfigMap
metadata:
  name: planrl-config
  labels: {app.kubernetes.io/name: planrl}
data:
  zenoh-router.json5: |
    // The zenoh router between all PlanRL services (eclipse/zenoh image, zenohd -c this file).
    // Peers do not relay for each other: every service is a client of this router.
    {
      mode: "router",
      listen: { endpoints: ["tcp/0.0.0.0:7447"] },
      // Endpoints are explicit: no multicast discovery, so a run never joins a stranger's network.
      scouting: { multicast: { enabled: false } },
      // Across machines and containers there is no shared /dev/shm.
      transport: { shared_memory: { enabled: false } },
      // To require TLS and passwords, switch the endpoint to tls/0.0.0.0:7447 and uncomment (see README.md):
      // transport: {
      //   link: { tls: { root_ca_certificate: "/etc/zenoh/ca.pem",
      //                  listen_certificate: "/etc/zenoh/router.pem", listen_private_key: "/etc/zenoh/router-key.pem" } },
      //   auth: { usrpwd: { dictionary_file: "/etc/zenoh/users.txt" } },
      // },
    }
  learner.toml: |
    # planrl learner --config deploy/learner.toml   (in the compose file: /etc/planrl/learner.toml)
    env_id = "PlanRL/Town-v0"
    run_dir = "/data/run"
    total_steps = 10_000_000
    max_policy_lag = 1
    checkpoint_every = 1
    keep_checkpoints = 5

    # PPO: the paper's schedule (common/ppo/update.py PRESETS["paper"]); on a CPU-only host consider the
    # small preset: samples_per_update = 4096, epochs = 4, learning_rate = 5e-5.
    [ppo]
    samples_per_update = 12288

    [wire]
    run = "default"
    mode = "client"
    connect = ["tcp/router:7447"]
  actor.toml: |
    # planrl actor --config deploy/actor.toml   (actor_id empty: the container's host name, unique per replica)
    env_id = "PlanRL/Town-v0"
    num_envs = 4
    segment_length = 128

    [wire]
    run = "default"
    mode = "client"
    connect = ["tcp/router:7447"]
  evaluator.toml: |
    # planrl evaluator --config deploy/evaluator.toml
    env_id = "PlanRL/Town-v0"
    results_dir = "/data/run/evaluation"
    episodes = 10
    num_envs = 2
    step_budget = 10_000_000
    total_steps = 10_000_000  # the learner's budget: its last checkpoint is always scored

    [wire]
    run = "default"
    mode = "client"
    connect = ["tcp/router:7447"]

    # PlanRL/Town-v0 in evaluation mode drives every route of the suite once per checkpoint.
    [env]
    mode = "eval"
    suite = "procedural_eval"
