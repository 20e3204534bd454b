# A ROS 2 robot (rmw_zenoh): its odometry and lidar come from ROS 2, the localiser's pose, the
# map -> odom transform and the particles go back to ROS 2 (what nav2 expects of AMCL), and it
# takes RViz's "2D Pose Estimate" on /initialpose. No ROS installation is needed on this side.
#   ROS side:  export RMW_IMPLEMENTATION=rmw_zenoh_cpp
#              ros2 run rmw_zenoh_cpp rmw_zenohd          # the ROS router, tcp/localhost:7447
#              (the robot's driver publishing /odom, /scan and odom -> base_link on /tf;
#               nav2 without its AMCL: this localiser takes its place)
#   this side: raspectloc up ros2 --log-dir runs/ros2
# Our router listens on 7448 (7447 is rmw_zenohd's) and connects to the ROS router, so our
# services (clients of ours) and the ROS nodes see each other's keys. Schema: deploy/README.md.
deployment: ros2
robot: ros2                     # our own keys under rsl/ros2 (the ROS topics are separate)

router:
  listen: [tcp/127.0.0.1:7448]  # our services connect here
  connect: [tcp/127.0.0.1:7447] # rmw_zenohd (edit for a ROS router on another host)
  reconnect_max_s: 1            # retry the ROS router every second until it is up

scenario:
  map: maps/hotel               # YOUR building's material map (raspectloc map ...); edit
  preset: field                 # the realistic preset's filter defaults (lidar + materials)
  seed: 0

# Stopped in stages (Ctrl-C, or the end of an exit_with service): odometry and probe, then
# the localiser, the recorder last, so it records everything (deploy/README.md).
services:
  localiser:
    kind: localiser
    health_timeout_s: 60        # the first start compiles the numba kernels
    restart: {policy: on-failure, burst: 3, interval_s: 600, backoff_s: 0.5}   # > 3 in 10 min: give up
    config:
      initial: {mode: saved, fallback: {mode: global}}   # or set it from RViz (/initialpose)
      state_file: "{run_dir}/localiser-state.json"
      filter:                   # combined mode: the lidar's ranges and the probe's spectra
        eps_range: 0.5          # (benchmarks/reports/2026-12-17-realism.md, "combined 0.5/0.5")
        eps_material: 0.5
        range_source: lidar
        lidar_mount: [0.0, 0.0, 0.0]   # base_link -> laser [m, m, rad]; edit, as below
      ros2:
        enabled: true
        graph: {domain_id: null, distribution: jazzy}    # null: ROS_DOMAIN_ID, else 0
        global_frame_id: map
        odom_frame_id: odom
        base_frame_id: base_link
        tf_broadcast: true
        transform_tolerance: 1.0

  recorder:
    kind: recorder
    optional: true
    config:
      output: "{run_dir}/recording.mcap"   # our messages (converted ROS input included);
      deployment: "{deployment_file}"      # `raspectloc export rosbag2` makes a bag of it

  odometry:                     # the ROS 2 relay: /odom and /scan onto our keys
    kind: odometry
    after: [localiser]
    config:
      source: ros2
      ros2:
        graph: {domain_id: null, distribution: jazzy}
        odom_topic: /odom
        odom_frame_id: odom
        base_frame_id: base_link
        scan_topic: /scan       # "" when the robot has no lidar (materials only)
        lidar_mount: [0.0, 0.0, 0.0]   # the same base_link -> laser as the localiser's

  probe:                        # the Raman head on its serial port (services/probe/PROTOCOL.md)
    kind: probe
    after: [localiser, recorder]
    config:
      driver: serial
      serial:
        port: /dev/ttyACM0      # edit; without hardware: `raspectloc probe-emulator` prints one
        axis_map: maps/hotel    # resample onto the map's spectral axis (the same map)
        arm_laser_at_start: false   # the laser stays off until armed (srv/probe/config)
