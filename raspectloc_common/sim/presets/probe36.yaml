# A realistic rotating probe: 36 readings per rotation, one rotation per second, each reading
# with its own stamp while the robot moves; 6 m range.
base: paper
description: "probe36: rotating probe, 36 readings per rotation at 1 Hz, 6 m range"
scan:
  mode: rotating
  bearings: 36
  bearing_start_deg: -180.0
  rotation_hz: 1.0
probe:
  max_range_m: 6.0
