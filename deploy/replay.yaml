# Replay a recording's sensor streams into a fresh localiser and viewer (the recorded loc/*
# estimates are not replayed, so they do not mix with the new ones). Record one first with
#   raspectloc up sim --log-dir runs/sim
# then, in the same folder,
#   raspectloc up replay --log-dir runs/replay
deployment: replay
robot: replay                   # its own root: never mixes with a live deployment

router:
  listen: [tcp/127.0.0.1:7448]

scenario:
  map: maps/hotel
  preset: paper
  seed: 0

services:
  localiser:
    kind: localiser
    health_timeout_s: 60
    config:
      initial: {mode: global}
  viewer:
    kind: viewer
    after: [localiser]
    config:
      rrd: "{run_dir}/replay.rrd"
  replay:
    kind: replay
    after: [localiser, viewer]
    exit_with: true             # the deployment ends with the recording
    restart: {policy: never}
    config:
      input: runs/sim/recording.mcap          # relative to the folder you start in
      rate: 1.0
      keys: [odom, probe/scan, sim/truth, sim/clock]
