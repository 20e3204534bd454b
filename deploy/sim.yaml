# Everything on one host: simulated odometry and probe on the embedded hotel map, the localiser
# starting from an unknown pose (global localisation), a recorder and a viewer writing .rrd.
#   raspectloc up sim [--log-dir runs/sim]      ('{run_dir}' = that folder; or deploy/sim.yaml)
# Schema: deploy/README.md. Each config: section holds the keys of that service's parameters
# (see `raspectloc <kind> --help`); the scenario: values are merged in (deploy/README.md).
deployment: sim
robot: sim                      # key root rsl/sim
# no workdir: services run in (and relative paths start from) the folder you start in;
# maps/hotel is that folder's, or the embedded map if it has none

router:
  listen: [tcp/127.0.0.1:7447]  # services connect here (mode client)

scenario:                       # shared by odometry, probe, localiser, viewer, recorder
  map: maps/hotel
  preset: paper
  seed: 0
  route:                        # lobby -> along the corridor -> into room S6 (65 s sim time)
    waypoints: [[1.5, 7.5], [30.0, 7.5], [30.0, 5.0]]
    speed_m_s: 0.5

# Stopped in stages (Ctrl-C, or the end of an exit_with service): odometry and probe, then
# the localiser, the viewer, the recorder last, so it records everything (deploy/README.md).
services:
  localiser:
    kind: localiser
    health_timeout_s: 60        # the first start compiles the numba kernels
    restart: {policy: on-failure, burst: 3, interval_s: 600, backoff_s: 0.5}   # > 3 in 10 min: give up
    config:
      initial: {mode: saved, fallback: {mode: global}}   # global at first; after a restart
      state_file: "{run_dir}/localiser-state.json"       # it resumes from the saved pose
      filter:
        # One thread: the simulated probe and odometry share this host's two cores, and a
        # parallel kernel waits for its slowest thread; scan-to-pose p99 23 ms with one
        # thread against 28-39 ms with two (benchmarks/reports/2026-12-17-bench-speed-night.md).
        threads: 1

  recorder:
    kind: recorder
    optional: true              # skipped (with a message) when the recorder is not installed
    config:
      output: "{run_dir}/recording.mcap"
      deployment: "{deployment_file}"   # attached to the recording, as is the map

  viewer:
    kind: viewer
    after: [localiser]
    config:
      rrd: "{run_dir}/sim.rrd"

  probe:
    kind: probe
    after: [localiser, recorder]
    config:
      driver: sim               # scenario values go into its sim: section

  odometry:                     # drives the tour and owns the sim clock; the run ends with it
    kind: odometry
    after: [probe, viewer]
    exit_with: true
    config:
      source: sim               # scenario values go into its sim: section
      sim:
        speed: 2.0              # sim time per wall time: about 35 s for the 65 s tour
        start_delay_s: 1.0
