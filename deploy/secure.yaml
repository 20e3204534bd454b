# deploy/split.yaml with mutual TLS and access control: every link (router <-> router and
# service <-> router) is TLS where both sides show a certificate of the deployment's own CA,
# and each router lets an identity (its certificate's common name) send only what it may.
#   raspectloc certs --out certs --identity turtle1 --identity base --identity viewer \
#       --host base-station.local      # once, on a trusted machine; then copy to each host
#                                      # ca.pem, <its identity>.pem and <its identity>-key.pem
#   base$   raspectloc up secure --host base        (in the folder holding certs/)
#   robot$  raspectloc up secure --host robot
#   laptop$ raspectloc up secure --host viewer
# Who may do what (deny by default; the identities may subscribe/read under the root, one
# confined to robots: only under theirs):
#   turtle1 (the robot: its identity is its name) publish scans and odometry, answer
#           srv/probe/*, all under its own key root rsl/turtle1 only (robots: [turtle1]),
#           and read nothing else
#   base    publish poses (loc/*), answer and call srv/loc/*, call srv/probe/config (laser)
#   viewer  only read: subscribe, call srv/loc/status
# A certificate from another CA, or none, cannot connect; one of this CA with another name
# connects but may do nothing.
# A fleet on one router: give every robot its own identity confined to its own root
# (turtle2: {robots: [turtle2], publish: ..., serve: ...}) and list the roots the base serves
# under its robots: [turtle1, turtle2]; robot A's certificate can then neither publish on,
# call, serve nor read robot B's keys (tests/services/test_fleet_isolation.py).
# Replace base-station.local with the base's name or address
# (it must be one of the --host names the certificates were made for).
deployment: secure
robot: turtle1                  # key root rsl/turtle1

security:
  certs: certs                  # folder (relative to the folder you start in): ca.pem, <identity>.pem,
                                # <identity>-key.pem as raspectloc certs writes them
  identities: [turtle1, base, viewer]
  access:                       # key expressions relative to the root
    turtle1:
      robots: [turtle1]         # confined to rsl/turtle1 (send and read)
      publish: [probe/scan, odom, sim/**]
      serve: [srv/probe/**]
    base:
      publish: [loc/**]
      serve: [srv/loc/**]
      call: [srv/loc/**, srv/probe/config]   # the operator at the base station
    viewer:
      call: [srv/loc/status]

hosts:
  base:
    router:
      listen: [tls/0.0.0.0:7447]          # the robot's and the viewer's routers connect here
      lease_s: 3                          # notice a cut link in 3 s, not Zenoh's 10 s
      identity: base                      # router and (by default) its services use base.pem
    services: [localiser, recorder]
  robot:
    router:
      listen: [tls/127.0.0.1:7447]        # only its own services connect here
      connect: [tls/base-station.local:7447]
      lease_s: 3
      reconnect_max_s: 1                  # retry the base at least every second
      identity: turtle1
    services: [probe, odometry]
  viewer:
    router:
      listen: [tls/127.0.0.1:7447]
      connect: [tls/base-station.local:7447]
      lease_s: 3
      reconnect_max_s: 1
      identity: viewer
    services: [viewer]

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

  # ---- host robot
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

  # ---- host viewer (a laptop): reads only
  viewer:
    kind: viewer
    after: [localiser]
    config:
      rrd: "{run_dir}/secure.rrd"
