# A realistic robot, for worlds that are not the map (--world): a TurtleBot-sized base with a
# rotating Raman probe reading at most 20 spectra per second at a standoff of at most 3 m,
# spectra from an instrument model (not the map's library), physical timing, a probe clock
# offset from the odometry's, a probe mount the filter knows only nominally, wheel odometry
# with radius and track errors and slip, and a 2-D lidar. Nothing here is tuned to the filter.
base: paper
description: "field: rotating probe 20 readings/s at <= 3 m, instrument spectra, physical timing, wheel odometry, lidar"
spectra: instrument
scan:
  timing: physical
  mode: rotating
  bearings: 20                   # one reading every 18 deg
  bearing_start_deg: -180.0
  rotation_hz: 1.0               # 20 readings per second: 40 ms integration + 10 ms dead time
  dead_time_s: 0.01              # CCD readout and the motor's step between readings
probe:
  max_range_m: 3.0               # standoff of a Raman probe with a long-working-distance lens
  min_range_m: 0.05
  integration_time_s: 0.04       # the same for every reading
  nominal_integration_time_s: 0.01
  laser_power_w: 0.1
  nominal_laser_power_w: 0.1
  range_noise_sigma_m: 0.02      # the probe head's own range finder, when ranges are simulated
clock:
  offset_s: 0.025                # the probe board stamps 25 ms late against the base's clock
  drift_ppm: 50.0
mount:
  actual: [0.11, 0.0, 0.0175]      # 0.11 m ahead of the base frame, 1 deg off
  nominal: [0.10, 0.0, 0.0]      # what the robot's description says (1 cm and 1 deg off)
instrument:
  pixels: 1024
  laser_nm: 785.0
  wavelength_coeffs: [788.0933, 0.12532, -2.0e-6, 0.0]   # 50-1800 cm^-1: covers both maps' libraries
  line_shape: voigt
  line_fwhm_cm: 6.0
  lorentz_fraction: 0.3
  calibration_offset_cm: 3.0     # drawn once per run within +-3 cm^-1
  calibration_stretch: 0.002     # and +-0.2 % stretch
  peak_signal_e_at_1m: 10000.0
  dark_current_e_per_s: 1000.0
  read_noise_e: 10.0
  full_well_e: 200000.0
  adc_gain_counts_per_e: 0.3
  full_scale_counts: 65535.0
  cosmic_ray_rate: 0.02
  # Relative Raman cross-sections (25x between the weakest and the strongest scatterer) and
  # fluorescence relative to each material's own Raman peak, drawn per reading (at least as
  # strong as the Raman peak for door, painted wood, painted wall and wood). Names of the CVSSP
  # map (wall, door, window, painted wood, metal, plastic) and of the hotel map.
  materials:
    - {name: wall, cross_section: 1.0, fluorescence: [0.3, 1.0]}
    - {name: door, cross_section: 0.5, fluorescence: [1.0, 3.0]}          # plywood: lignin
    - {name: window, cross_section: 0.15, fluorescence: [0.2, 0.8]}       # glass: weak
    - {name: painted wood, cross_section: 0.6, fluorescence: [1.5, 4.0]}  # paint binders
    - {name: metal, cross_section: 0.08, fluorescence: [0.0, 0.2]}        # oxide layer only
    - {name: plastic, cross_section: 2.0, fluorescence: [0.1, 0.5]}
    - {name: painted wall, cross_section: 0.8, fluorescence: [1.0, 3.0]}
    - {name: plaster, cross_section: 0.6, fluorescence: [0.3, 1.0]}
    - {name: concrete, cross_section: 0.4, fluorescence: [0.5, 2.0]}
    - {name: wood, cross_section: 0.3, fluorescence: [2.0, 6.0]}
    - {name: pvc, cross_section: 1.2, fluorescence: [0.2, 0.8]}
    - {name: polyethylene, cross_section: 1.5, fluorescence: [0.05, 0.3]}
    - {name: polystyrene, cross_section: 2.0, fluorescence: [0.05, 0.3]}
    - {name: glass, cross_section: 0.1, fluorescence: [0.3, 1.5]}
    - {name: steel, cross_section: 0.05, fluorescence: [0.0, 0.2]}
  default_optics: {name: "*", cross_section: 0.5, fluorescence: [0.5, 2.0]}   # unknown objects
odometry:
  model: wheel
  rate_hz: 50.0
  start: zero
  wheel:
    wheel_radius_m: 0.033
    track_width_m: 0.16
    ticks_per_rev: 4096
    left_radius_error: 0.006     # true radii 0.6 % and 0.5 % larger than nominal: the
    right_radius_error: 0.005    # odometry under-reports distance and curves 0.36 deg/m
    track_width_error: 0.02      # the contact points sit 2 % wider apart than nominal
    slip_rate_per_m: 0.05        # a slip event every 20 m on average
    slip_distance_m: 0.03        # over 3 cm of travel
    slip_magnitude: 0.2          # the slipping wheel's encoder turns 20 % more than the ground
    travel_noise_per_sqrt_m: 0.001
    travel_noise_speed_gain_s_per_m: 1.0
lidar:
  enabled: true
  beams: 360
  rate_hz: 10.0
  range_min_m: 0.12
  max_range_m: 12.0
  sigma_m: 0.02
  mount: [-0.032, 0.0, 0.0]      # behind the base frame, as on a TurtleBot3
filter:
  # Untuned: nav2's update gating; the paper preset's motion noise.
  update_min_d: 0.25
  update_min_a: 0.2
  alpha1: 0.006
  alpha2: 0.0024
  alpha3: 0.006
  alpha4: 0.00015
  # No reading wasted: readings of scans the gate skips join the next update (the probe
  # rotates, so a scan between updates is most of a turn). The probe and lidar mounts come
  # from mount.nominal and lidar.mount above (raspectloc_common.experiment.filter_params_for).
  accumulate_readings: true
  # Chosen by consistency (benchmarks/reports/2026-12-17-tempering.md, tour 0, seeds 0-2):
  # 0.05 is the largest tried whose mean 2-D NEES lies in 1-4 here (3.42; 0.1 gives 7.32,
  # over-confident). The paper preset keeps the default 0.1 (NEES 1.30 there).
  reading_temperature: 0.05
