# The one declared list of processes. `micron up` starts the router, then these, in order;
# docker-compose.yml mirrors this list service for service and command for command
# (tests/foundation/test_compose.py proves it). `micron service NAME` runs one of them.
# A service marked `optional` starts only when asked (`micron up --with NAME`, a compose profile).
router:
  command: [micron, router]
services:
  - name: hardware_sim
    entry: services.device.node:main
    command: [micron, service, hardware_sim]
    doc: the device node serving the simulator driver (swap the driver for real hardware)
  - name: vision
    entry: services.vision.node:main
    command: [micron, service, vision]
    doc: beam and tip detection, calibration, surface reconstruction
  - name: tracker
    entry: services.tracker.node:main
    command: [micron, service, tracker]
    doc: eyeSLAM-style vessel mapping and 3D eye tracking
  - name: controller
    entry: services.controller.node:main
    command: [micron, service, controller]
    doc: visual servoing, depth limit, Kalman filter, trigger and interlock
  - name: orchestrator
    entry: orchestrator.node:main
    command: [micron, service, orchestrator]
    doc: the session's phases, plan and result
  - name: recorder
    entry: services.recorder.node:main
    command: [micron, service, recorder]
    doc: every key of the namespace into MCAP
  - name: scoring
    entry: services.scoring.node:main
    command: [micron, service, scoring]
    doc: scores a session against simulator truth and the post-operative image (the only reader of sim/truth besides the recorder)
  - name: web
    entry: services.web.node:main
    command: [micron, service, web]
    doc: the web monitor (cameras, plan, burns, start / pause / abort), port 8080 or MICRON_WEB_PORT
  - name: foxglove
    entry: services.foxglove.node:main
    command: [micron, service, foxglove]
    doc: the Foxglove bridge (every key as JSON, cameras as CompressedImage), port 8765 or MICRON_FOXGLOVE_PORT
  - name: ros2
    entry: services.ros2.node:main
    command: [micron, service, ros2]
    optional: true
    doc: the rig as ROS 2 topics (rmw_zenoh keys, CDR, liveliness) under CRTK names; read-only; off unless asked
