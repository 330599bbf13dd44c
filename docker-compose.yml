# Generated from configs/services.yaml by `python -m protocol.composegen`: edit the graph, not this
# file (tests/foundation/test_compose.py checks that they agree and that compose accepts it).
# Clients connect to the router by service name with scouting off (no multicast between containers),
# over mutual TLS, each as its own identity: its certificate, key and password are its secrets, made by
# `micron up` (or `micron credentials`) in MICRON_STATE_DIR (default .micron/ here; never committed).
# The router is `micron router` from this image (the access control generated from the graph) and is
# published on the host's loopback; MICRON_ROUTER_BIND=0.0.0.0 opens it to other hosts (still mTLS).
x-service: &service
  build: .
  image: micron-laser:latest
  depends_on: [router]
  restart: unless-stopped
  environment:
    MICRON_ZENOH_CONNECT: tls/router:7447
    MICRON_CREDENTIALS: /run/secrets            # this service's own secrets, below
    MICRON_NAMESPACE: ${MICRON_NAMESPACE:-micron/rig0}
    MICRON_CLOCK: ${MICRON_CLOCK:-realtime}
    MICRON_SCENARIO: ${MICRON_SCENARIO:-clamped}
    OPENBLAS_NUM_THREADS: "1"            # deterministic reductions (see orchestrator/cli/launcher.py)
    OMP_NUM_THREADS: "1"
  volumes:
    - ./runs:/app/runs

services:
  router:
    build: .
    image: micron-laser:latest
    command: ["micron", "router", "--listen", "tls/0.0.0.0:7447"]
    environment:
      MICRON_NAMESPACE: ${MICRON_NAMESPACE:-micron/rig0}
      MICRON_CREDENTIALS: /run/secrets
    secrets:
      - {source: router_ca, target: ca.pem}
      - {source: router_cert, target: cert.pem}
      - {source: router_key, target: key.pem}
      - {source: router_usrpwd, target: usrpwd.txt}
    ports: ["${MICRON_ROUTER_BIND:-127.0.0.1}:7447:7447"]
    restart: unless-stopped
  hardware_sim:
    <<: *service
    command: ["micron", "service", "hardware_sim"]
    secrets:
      - {source: device_ca, target: ca.pem}
      - {source: device_cert, target: cert.pem}
      - {source: device_key, target: key.pem}
      - {source: device_password, target: password}
  vision:
    <<: *service
    command: ["micron", "service", "vision"]
    secrets:
      - {source: vision_ca, target: ca.pem}
      - {source: vision_cert, target: cert.pem}
      - {source: vision_key, target: key.pem}
      - {source: vision_password, target: password}
  tracker:
    <<: *service
    command: ["micron", "service", "tracker"]
    secrets:
      - {source: tracker_ca, target: ca.pem}
      - {source: tracker_cert, target: cert.pem}
      - {source: tracker_key, target: key.pem}
      - {source: tracker_password, target: password}
  controller:
    <<: *service
    command: ["micron", "service", "controller"]
    secrets:
      - {source: controller_ca, target: ca.pem}
      - {source: controller_cert, target: cert.pem}
      - {source: controller_key, target: key.pem}
      - {source: controller_password, target: password}
  orchestrator:
    <<: *service
    command: ["micron", "service", "orchestrator"]
    secrets:
      - {source: orchestrator_ca, target: ca.pem}
      - {source: orchestrator_cert, target: cert.pem}
      - {source: orchestrator_key, target: key.pem}
      - {source: orchestrator_password, target: password}
  recorder:
    <<: *service
    command: ["micron", "service", "recorder"]
    secrets:
      - {source: recorder_ca, target: ca.pem}
      - {source: recorder_cert, target: cert.pem}
      - {source: recorder_key, target: key.pem}
      - {source: recorder_password, target: password}
  scoring:
    <<: *service
    command: ["micron", "service", "scoring"]
    secrets:
      - {source: scoring_ca, target: ca.pem}
      - {source: scoring_cert, target: cert.pem}
      - {source: scoring_key, target: key.pem}
      - {source: scoring_password, target: password}
  web:
    <<: *service
    command: ["micron", "service", "web"]
    secrets:
      - {source: web_ca, target: ca.pem}
      - {source: web_cert, target: cert.pem}
      - {source: web_key, target: key.pem}
      - {source: web_password, target: password}
      - {source: web_token, target: token}
    environment:
      MICRON_ZENOH_CONNECT: tls/router:7447
      MICRON_CREDENTIALS: /run/secrets            # this service's own secrets, below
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
    secrets:
      - {source: foxglove_ca, target: ca.pem}
      - {source: foxglove_cert, target: cert.pem}
      - {source: foxglove_key, target: key.pem}
      - {source: foxglove_password, target: password}
    environment:
      MICRON_ZENOH_CONNECT: tls/router:7447
      MICRON_CREDENTIALS: /run/secrets            # this service's own secrets, below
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
    secrets:
      - {source: ros2_ca, target: ca.pem}
      - {source: ros2_cert, target: cert.pem}
      - {source: ros2_key, target: key.pem}
      - {source: ros2_password, target: password}
    profiles: ["ros2"]

secrets:
  router_ca: {file: "${MICRON_STATE_DIR:-./.micron}/router/ca.pem"}
  router_cert: {file: "${MICRON_STATE_DIR:-./.micron}/router/cert.pem"}
  router_key: {file: "${MICRON_STATE_DIR:-./.micron}/router/key.pem"}
  router_usrpwd: {file: "${MICRON_STATE_DIR:-./.micron}/router/usrpwd.txt"}
  device_ca: {file: "${MICRON_STATE_DIR:-./.micron}/identities/device/ca.pem"}
  device_cert: {file: "${MICRON_STATE_DIR:-./.micron}/identities/device/cert.pem"}
  device_key: {file: "${MICRON_STATE_DIR:-./.micron}/identities/device/key.pem"}
  device_password: {file: "${MICRON_STATE_DIR:-./.micron}/identities/device/password"}
  vision_ca: {file: "${MICRON_STATE_DIR:-./.micron}/identities/vision/ca.pem"}
  vision_cert: {file: "${MICRON_STATE_DIR:-./.micron}/identities/vision/cert.pem"}
  vision_key: {file: "${MICRON_STATE_DIR:-./.micron}/identities/vision/key.pem"}
  vision_password: {file: "${MICRON_STATE_DIR:-./.micron}/identities/vision/password"}
  tracker_ca: {file: "${MICRON_STATE_DIR:-./.micron}/identities/tracker/ca.pem"}
  tracker_cert: {file: "${MICRON_STATE_DIR:-./.micron}/identities/tracker/cert.pem"}
  tracker_key: {file: "${MICRON_STATE_DIR:-./.micron}/identities/tracker/key.pem"}
  tracker_password: {file: "${MICRON_STATE_DIR:-./.micron}/identities/tracker/password"}
  controller_ca: {file: "${MICRON_STATE_DIR:-./.micron}/identities/controller/ca.pem"}
  controller_cert: {file: "${MICRON_STATE_DIR:-./.micron}/identities/controller/cert.pem"}
  controller_key: {file: "${MICRON_STATE_DIR:-./.micron}/identities/controller/key.pem"}
  controller_password: {file: "${MICRON_STATE_DIR:-./.micron}/identities/controller/password"}
  orchestrator_ca: {file: "${MICRON_STATE_DIR:-./.micron}/identities/orchestrator/ca.pem"}
  orchestrator_cert: {file: "${MICRON_STATE_DIR:-./.micron}/identities/orchestrator/cert.pem"}
  orchestrator_key: {file: "${MICRON_STATE_DIR:-./.micron}/identities/orchestrator/key.pem"}
  orchestrator_password: {file: "${MICRON_STATE_DIR:-./.micron}/identities/orchestrator/password"}
  recorder_ca: {file: "${MICRON_STATE_DIR:-./.micron}/identities/recorder/ca.pem"}
  recorder_cert: {file: "${MICRON_STATE_DIR:-./.micron}/identities/recorder/cert.pem"}
  recorder_key: {file: "${MICRON_STATE_DIR:-./.micron}/identities/recorder/key.pem"}
  recorder_password: {file: "${MICRON_STATE_DIR:-./.micron}/identities/recorder/password"}
  scoring_ca: {file: "${MICRON_STATE_DIR:-./.micron}/identities/scoring/ca.pem"}
  scoring_cert: {file: "${MICRON_STATE_DIR:-./.micron}/identities/scoring/cert.pem"}
  scoring_key: {file: "${MICRON_STATE_DIR:-./.micron}/identities/scoring/key.pem"}
  scoring_password: {file: "${MICRON_STATE_DIR:-./.micron}/identities/scoring/password"}
  web_ca: {file: "${MICRON_STATE_DIR:-./.micron}/identities/web/ca.pem"}
  web_cert: {file: "${MICRON_STATE_DIR:-./.micron}/identities/web/cert.pem"}
  web_key: {file: "${MICRON_STATE_DIR:-./.micron}/identities/web/key.pem"}
  web_password: {file: "${MICRON_STATE_DIR:-./.micron}/identities/web/password"}
  web_token: {file: "${MICRON_STATE_DIR:-./.micron}/identities/web/token"}
  foxglove_ca: {file: "${MICRON_STATE_DIR:-./.micron}/identities/foxglove/ca.pem"}
  foxglove_cert: {file: "${MICRON_STATE_DIR:-./.micron}/identities/foxglove/cert.pem"}
  foxglove_key: {file: "${MICRON_STATE_DIR:-./.micron}/identities/foxglove/key.pem"}
  foxglove_password: {file: "${MICRON_STATE_DIR:-./.micron}/identities/foxglove/password"}
  ros2_ca: {file: "${MICRON_STATE_DIR:-./.micron}/identities/ros2/ca.pem"}
  ros2_cert: {file: "${MICRON_STATE_DIR:-./.micron}/identities/ros2/cert.pem"}
  ros2_key: {file: "${MICRON_STATE_DIR:-./.micron}/identities/ros2/key.pem"}
  ros2_password: {file: "${MICRON_STATE_DIR:-./.micron}/identities/ros2/password"}
