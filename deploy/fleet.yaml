# A fleet of 4 simulated robot(s) on the hotel map behind one router (the
# base station's). Generated, do not edit by hand; regenerate with
#   raspectloc fleet generate 4 OUTDIR
# Each service's robot: is its key root rsl/<robot>; docs/fleet.md explains the layout.
#   raspectloc up fleet [--log-dir runs/fleet]
deployment: fleet
robot: base
router:
  listen: ['tcp/127.0.0.1:7447']
scenario: {map: maps/hotel, preset: paper, seed: 0}
services:
  robot1-localiser:
    kind: localiser
    robot: robot1
    health_timeout_s: 120
    restart: {policy: on-failure, burst: 3, interval_s: 600, backoff_s: 0.5}
    config:
      initial:
        mode: saved
        fallback: {mode: global}
      state_file: '{run_dir}/robot1-localiser-state.json'
      seed: 0
      filter: {threads: 1}
  robot1-probe:
    kind: probe
    robot: robot1
    after: [robot1-localiser]
    config:
      driver: sim
      sim:
        route:
          waypoints:
          - [37.0, 7.5]
          - [3.0, 7.5]
          - [3.0, 5.0]
          - [3.0, 7.5]
          - [37.0, 7.5]
          speed_m_s: 0.5
        seed: 0
  robot1-odometry:
    kind: odometry
    robot: robot1
    after: [robot1-probe]
    config:
      source: sim
      sim:
        route:
          waypoints:
          - [37.0, 7.5]
          - [3.0, 7.5]
          - [3.0, 5.0]
          - [3.0, 7.5]
          - [37.0, 7.5]
          speed_m_s: 0.5
        seed: 0
        speed: 1.0
        start_delay_s: 1.0
  robot2-localiser:
    kind: localiser
    robot: robot2
    health_timeout_s: 120
    restart: {policy: on-failure, burst: 3, interval_s: 600, backoff_s: 0.5}
    config:
      initial:
        mode: saved
        fallback: {mode: global}
      state_file: '{run_dir}/robot2-localiser-state.json'
      seed: 1
      filter: {threads: 1}
  robot2-probe:
    kind: probe
    robot: robot2
    after: [robot2-localiser]
    config:
      driver: sim
      sim:
        route:
          waypoints:
          - [37.0, 7.5]
          - [3.0, 7.5]
          - [3.0, 10.0]
          - [3.0, 7.5]
          - [37.0, 7.5]
          speed_m_s: 0.5
        seed: 1
  robot2-odometry:
    kind: odometry
    robot: robot2
    after: [robot2-probe]
    config:
      source: sim
      sim:
        route:
          waypoints:
          - [37.0, 7.5]
          - [3.0, 7.5]
          - [3.0, 10.0]
          - [3.0, 7.5]
          - [37.0, 7.5]
          speed_m_s: 0.5
        seed: 1
        speed: 1.0
        start_delay_s: 1.0
  robot3-localiser:
    kind: localiser
    robot: robot3
    health_timeout_s: 120
    restart: {policy: on-failure, burst: 3, interval_s: 600, backoff_s: 0.5}
    config:
      initial:
        mode: saved
        fallback: {mode: global}
      state_file: '{run_dir}/robot3-localiser-state.json'
      seed: 2
      filter: {threads: 1}
  robot3-probe:
    kind: probe
    robot: robot3
    after: [robot3-localiser]
    config:
      driver: sim
      sim:
        route:
          waypoints:
          - [37.0, 7.5]
          - [16.5, 7.5]
          - [16.5, 5.0]
          - [16.5, 7.5]
          - [37.0, 7.5]
          speed_m_s: 0.5
        seed: 2
  robot3-odometry:
    kind: odometry
    robot: robot3
    after: [robot3-probe]
    config:
      source: sim
      sim:
        route:
          waypoints:
          - [37.0, 7.5]
          - [16.5, 7.5]
          - [16.5, 5.0]
          - [16.5, 7.5]
          - [37.0, 7.5]
          speed_m_s: 0.5
        seed: 2
        speed: 1.0
        start_delay_s: 1.0
  robot4-localiser:
    kind: localiser
    robot: robot4
    health_timeout_s: 120
    restart: {policy: on-failure, burst: 3, interval_s: 600, backoff_s: 0.5}
    config:
      initial:
        mode: saved
        fallback: {mode: global}
      state_file: '{run_dir}/robot4-localiser-state.json'
      seed: 3
      filter: {threads: 1}
  robot4-probe:
    kind: probe
    robot: robot4
    after: [robot4-localiser]
    config:
      driver: sim
      sim:
        route:
          waypoints:
          - [37.0, 7.5]
          - [16.5, 7.5]
          - [16.5, 10.0]
          - [16.5, 7.5]
          - [37.0, 7.5]
          speed_m_s: 0.5
        seed: 3
  robot4-odometry:
    kind: odometry
    robot: robot4
    after: [robot4-probe]
    config:
      source: sim
      sim:
        route:
          waypoints:
          - [37.0, 7.5]
          - [16.5, 7.5]
          - [16.5, 10.0]
          - [16.5, 7.5]
          - [37.0, 7.5]
          speed_m_s: 0.5
        seed: 3
        speed: 1.0
        start_delay_s: 1.0
