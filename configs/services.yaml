# The graph: every process of the rig and the keys it exchanges, in one place (as a dataflow file
# declares its nodes). Read by protocol/graph.py; from it come the launcher's list (`micron up`,
# `micron service NAME`), docker-compose.yml (`python -m protocol.composegen`), the publisher and
# subscriber columns of docs/protocol.md (`python -m protocol.docgen`), and the check every node makes
# when it declares a key (services/node.py refuses a key its service does not list here).
#
# Per service:
#   name, entry (module:function), command (argv; compose runs the same), doc
#   publishes   keys it puts
#   subscribes  keys it subscribes to
#   serves      keys it answers queries on (a queryable)
#   queries     keys it sends queries to (get)
#   liveliness  liveliness tokens it declares
#   watches     liveliness key expressions it subscribes to
#   compose     optional extras for its docker-compose entry (environment, ports)
#   optional    true: started only when asked (`micron up --ros2`, a compose profile)
#   external    absolute key expressions it declares outside the namespace (ROS 2's rmw_zenoh keys)
# Keys are relative to the namespace (MICRON_NAMESPACE, default micron/rig0) and may be Zenoh key
# expressions: `*` is one chunk, `**` any number. Every service also publishes `<name>/heartbeat`
# and `<name>/status`, and holds the liveliness token `alive/<name>`; the loader adds those, so they
# are not written below.
# `clients` are processes that are not services (the `micron` verbs, monitors, examples): the same
# fields, no entry or command.
router:
  command: [micron, router]
services:
  - name: hardware_sim
    entry: services.device.node:main
    command: [micron, service, hardware_sim]
    doc: the device node serving the simulator driver (swap the driver for real hardware)
    publishes: [device/asap/pose, device/camera/left, device/camera/right, device/laser/event, device/status,
                sim/truth/state, sim/truth/burn, sim/truth/postop]
    subscribes: [device/cmd/goal, device/cmd/enable, device/cmd/operator, device/cmd/laser, device/cmd/arm,
                 device/cmd/permit, device/cmd/plan, tracker/pose, sim/cmd/reset, sim/cmd/postop]
    watches: [lockstep/*, alive/orchestrator]
  - name: vision
    entry: services.vision.node:main
    command: [micron, service, vision]
    doc: beam and tip detection, calibration, surface reconstruction
    publishes: [vision/result, vision/calibration, vision/surface]
    subscribes: [device/camera/left, device/camera/right, device/asap/pose, device/laser/event]
    serves: [vision/rpc]
    liveliness: [lockstep/vision]
  - name: tracker
    entry: services.tracker.node:main
    command: [micron, service, tracker]
    doc: eyeSLAM-style vessel mapping and 3D eye tracking
    publishes: [tracker/pose]
    subscribes: [device/camera/left, vision/calibration, vision/surface, session/plan]
    liveliness: [lockstep/tracker]
  - name: controller
    entry: services.controller.node:main
    command: [micron, service, controller]
    doc: visual servoing, depth limit, Kalman filter, trigger and interlock
    publishes: [device/cmd/goal, device/cmd/laser, device/cmd/enable, device/cmd/arm, device/cmd/operator,
                controller/state]
    subscribes: [device/asap/pose, vision/result, tracker/pose, vision/calibration, vision/surface,
                 device/laser/event, controller/cmd, session/state, device/cmd/permit]
    liveliness: [lockstep/controller]
    watches: [lockstep/*]
  - name: orchestrator
    entry: orchestrator.node:main
    command: [micron, service, orchestrator]
    doc: the session's phases, plan and result
    publishes: [device/cmd/permit, device/cmd/plan, sim/cmd/reset, controller/cmd, session/plan, session/state,
                session/progress]
    subscribes: [session/cmd, device/status, controller/state, device/asap/pose, device/laser/event,
                 scoring/result, vision/result, "*/heartbeat", recorder/status]
    watches: [alive/*]
    queries: [vision/rpc]
  - name: recorder
    entry: services.recorder.node:main
    command: [micron, service, recorder]
    doc: every key of the namespace but simulator truth into MCAP (truth is scoring's, which keeps its own truth.mcap)
    # every key prefix of the rig but sim/truth (the router refuses a graph where the recorder could hear it)
    subscribes: [device/**, vision/**, tracker/**, controller/**, session/**, scoring/**, sim/cmd/**,
                 "*/heartbeat", "*/status"]
  - name: scoring
    entry: services.scoring.node:main
    command: [micron, service, scoring]
    doc: scores a session against simulator truth and the post-operative image (the only reader of sim/truth; keeps what it read in <run>/truth.mcap)
    publishes: [sim/cmd/postop, scoring/result]
    subscribes: [sim/truth/state, sim/truth/burn, sim/truth/postop, session/plan, session/state, vision/calibration,
                 vision/surface]
  - name: web
    entry: services.web.node:main
    command: [micron, service, web]
    doc: the web monitor (cameras, plan, burns, start / pause / abort), port 8080 or MICRON_WEB_PORT
    publishes: [session/cmd]
    subscribes: ["*/heartbeat", session/state, session/progress, session/plan, controller/state, device/status,
                 device/cmd/laser, device/cmd/arm, device/cmd/permit, device/laser/event, scoring/result, vision/calibration, tracker/pose,
                 vision/result, device/camera/left, device/camera/right]
    compose:
      environment: {MICRON_WEB_HOST: 0.0.0.0, MICRON_RUNS_DIR: /app/runs}
      ports: ["127.0.0.1:8080:8080"]
  - name: foxglove
    entry: services.foxglove.node:main
    command: [micron, service, foxglove]
    doc: the Foxglove bridge (every key as JSON, cameras as CompressedImage), port 8765 or MICRON_FOXGLOVE_PORT
    subscribes: [device/**, vision/**, tracker/**, controller/**, session/**, scoring/**, sim/cmd/**,
                 "*/heartbeat", "*/status"]
    compose:
      environment: {MICRON_FOXGLOVE_HOST: 0.0.0.0}
      ports: ["127.0.0.1:8765:8765"]
  - name: ros2
    entry: services.ros2.node:main
    command: [micron, service, ros2]
    optional: true
    doc: the rig as ROS 2 topics (rmw_zenoh keys, CDR, liveliness) under CRTK names; read-only; off unless asked
    subscribes: [device/asap/pose, device/camera/left, device/camera/right, device/cmd/goal, device/status,
                 device/laser/event, vision/calibration, vision/surface, vision/result, controller/state,
                 session/plan, session/state, scoring/result]
    external: ["*/**", "@ros2_lv/**"]
clients:
  - name: cli
    doc: "`micron session`, `calibrate`, `bench`, `status`, `sim rate`: start and watch a session (`calibrate` reads truth beside the estimate as the scoring identity)"
    publishes: [session/cmd]
    subscribes: [session/state, session/progress, "*/heartbeat", router/status, vision/result, device/asap/pose,
                 device/camera/left]
    watches: [alive/orchestrator]
  - name: replay
    doc: "`micron replay`: republishes a recording's keys (into <ns>-replay; commands only with --commands, never to a live device)"
    subscribes: [device/status, "*/heartbeat"]
    publishes: ["**"]
  - name: monitor
    doc: "`micron monitor` and examples/monitor.py: read-only views"
    subscribes: ["*/heartbeat", session/state, session/progress, session/plan, controller/state, device/status,
                 device/cmd/laser, device/cmd/arm, device/cmd/permit, device/laser/event, scoring/result, vision/calibration, tracker/pose,
                 vision/result]
