# Generated from configs/services.yaml by `python -m protocol.composegen`: edit the graph, not this
# file (tests/foundation/test_compose.py checks that they agree and that compose accepts it).
# Clients connect to the router by service name with scouting off (no multicast between containers).
x-service: &service
  build: .
  image: micron-laser:latest
  depends_on: [router]
  restart: unless-stopped
  environment:
    MICRON_ZENOH_CONNECT: tcp/router:7447
    MICRON_NAMESPACE: ${MICRON_NAMESPACE:-micron/rig0}
    MICRON_CLOCK: ${MICRON_CLOCK:-realtime}
    MICRON_SCENARIO: ${MICRON_SCENARIO:-clamped}
    OPENBLAS_NUM_THREADS: "1"            # deterministic reductions (see orchestrator/cli/launcher.py)
    OMP_NUM_THREADS: "1"
  volumes:
    - ./runs:/app/runs

services:
  router:
    image: eclipse/zenoh:1.10.1
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports: ["7447:7447"]
    restart: unless-stopped
  hardware_sim:
    <<: *service
    command: ["micron", "service", "hardware_sim"]
  vision:
    <<: *service
    command: ["micron", "service", "vision"]
  tracker:
    <<: *service
    command: ["micron", "service", "tracker"]
  controller:
    <<: *service
    command: ["micron", "service", "controller"]
  orchestrator:
    <<: *service
    command: ["micron", "service", "orchestrator"]
  recorder:
    <<: *service
    command: ["micron", "service", "recorder"]
  scoring:
    <<: *service
    command: ["micron", "service", "scoring"]
  web:
    <<: *service
    command: ["micron", "service", "web"]
    environment:
      MICRON_ZENOH_CONNECT: tcp/router:7447
      MICRON_NAMESPACE: ${MICRON_NAMESPACE:-micron/rig0}
      MICRON_CLOCK: ${MICRON_CLOCK:-realtime}
      MICRON_SCENARIO: ${MICRON_SCENARIO:-clamped}
      OPENBLAS_NUM_THREADS: "1"            # deterministic reductions (see orchestrator/cli/launcher.py)
      OMP_NUM_THREADS: "1"
      MICRON_WEB_HOST: 0.0.0.0
      MICRON_RUNS_DIR: /app/runs
    ports: ["127.0.0.1:8080:8080"]
  foxglove:
    <<: *service
    command: ["micron", "service", "foxglove"]
    environment:
      MICRON_ZENOH_CONNECT: tcp/router:7447
      MICRON_NAMESPACE: ${MICRON_NAMESPACE:-micron/rig0}
      MICRON_CLOCK: ${MICRON_CLOCK:-realtime}
      MICRON_SCENARIO: ${MICRON_SCENARIO:-clamped}
      OPENBLAS_NUM_THREADS: "1"            # deterministic reductions (see orchestrator/cli/launcher.py)
      OMP_NUM_THREADS: "1"
      MICRON_FOXGLOVE_HOST: 0.0.0.0
    ports: ["127.0.0.1:8765:8765"]
  ros2:
    <<: *service
    command: ["micron", "service", "ros2"]
    profiles: ["ros2"]
