# Two hosts: the probe and odometry on the robot's small board, the localiser, recorder and
# viewer on a base computer. Each host runs its own supervisor and router:
#   base$  raspectloc up split --host base
#   robot$ raspectloc up split --host robot
# The robot's router connects to the base's router; each service connects to its own host's
# router. Replace base-station.local with the base's host name or address (reachable from the robot).
deployment: split
robot: turtle1                  # key root rsl/turtle1

hosts:
  base:
    router:
      listen: [tcp/0.0.0.0:7447]          # the robot's router connects here
      lease_s: 3                          # notice a cut link in 3 s, not Zenoh's 10 s
    services: [localiser, recorder, viewer]
  robot:
    router:
      listen: [tcp/127.0.0.1:7447]        # only its own services connect here
      connect: [tcp/base-station.local:7447]  # the base's router (edit)
      lease_s: 3
      reconnect_max_s: 1                  # retry the base at least every second
    services: [probe, odometry]

scenario:
  map: maps/hotel
  preset: paper
  seed: 0
  route:
    waypoints: [[1.5, 7.5], [30.0, 7.5], [30.0, 5.0]]
    speed_m_s: 0.5

services:
  # ---- host base
  localiser:
    kind: localiser
    health_timeout_s: 60
    config:
      initial: {mode: saved, fallback: {mode: global}}
      state_file: "{run_dir}/localiser-state.json"
  recorder:
    kind: recorder
    optional: true
    config:
      output: "{run_dir}/recording.mcap"
      deployment: "{deployment_file}"
  viewer:
    kind: viewer
    after: [localiser]
    config:
      rrd: "{run_dir}/split.rrd"

  # ---- host robot: waits for the base's localiser token (seen through the routers)
  probe:
    kind: probe
    after: [localiser]
    health_timeout_s: 30
    config:
      driver: sim
      block: false    # over a radio link fresh scans beat a backlog (tests/services/test_partition.py)
  odometry:
    kind: odometry
    after: [probe]
    exit_with: true
    config:
      source: sim
      block: false
      sim:
        speed: 2.0
        start_delay_s: 1.0
