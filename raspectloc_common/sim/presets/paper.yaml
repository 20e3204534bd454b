# The RaSpectLoc paper's setting (Thirgood et al., IROS 2023), an IDEALISATION: a full-circle
# sweep of 361 bearings at 1 degree, 12 m range, all 361 spectra at once five times a second
# (no instrument reads 1,805 spectra of 10 ms per second), observed spectra drawn from the map's
# own library (spectra: library), odometry noise of the same form as the filter's motion model.
# Kept so that today's numbers stay comparable; `field` is the realistic robot.
description: "paper (idealised): 361 bearings at 1 deg in one instant at 5 Hz, 12 m range, library spectra"
spectra: library
scan:
  timing: idealised              # all readings of a sweep at the scan stamp, at any rate
  mode: sweep
  bearings: 361
  bearing_start_deg: -180.0
  bearing_stop_deg: 180.0        # inclusive, as in the paper (361 readings)
  rate_hz: 5.0                   # all readings of a sweep carry the scan stamp
probe:
  max_range_m: 12.0
  min_range_m: 0.05
  reference_range_m: 1.0
  peak_signal_e_at_1m: 10000.0   # strongest Raman bin at 1 m, nominal exposure
  laser_power_w: 0.1
  nominal_laser_power_w: 0.1
  integration_time_s: 0.01
  nominal_integration_time_s: 0.01
  fluorescence:
    amplitude_e_at_1m: [500.0, 3000.0]
    centre: [0.3, 1.3]           # fraction of the axis
    width: [0.4, 1.2]            # fraction of the axis span
  dark_current_e_per_s: 1000.0
  read_noise_e: 10.0
  cosmic_ray_rate: 0.01
  cosmic_ray_amplitude_e: [5000.0, 50000.0]
  cosmic_ray_max_width: 3
  adc_gain_counts_per_e: 1.0
  full_scale_counts: 65535.0
  range_noise_sigma_m: 0.01      # used only when ranges are simulated
odometry:
  # Motion-model noise drawn once per 0.1 m / 0.1 rad of true motion (rate independent):
  # 2 % of distance and 1 deg of yaw per sqrt(m), 2 % of rotation per sqrt(rad).
  alpha1: 0.004
  alpha2: 0.0015231
  alpha3: 0.004
  alpha4: 0.0001
  noise_segment_m: 0.1
  noise_segment_rad: 0.1
  # Small systematic bias: +0.5 % distance, +0.5 % rotation, 0.1 deg/m yaw drift.
  distance_scale_error: 0.005
  rotation_scale_error: 0.005
  yaw_bias_rad_per_m: 0.0017453
  rate_hz: 50.0
  start: zero
clutter:
  count: 0
filter:
  update_min_d: 0.26
  update_min_a: 0.26
  # The sim drift above per filter step of 0.26 m / 0.26 rad is alpha_sim * 0.1 / 0.26
  # (alpha1 0.0015, alpha2 0.00059, alpha3 0.0015, alpha4 0.00004); the filter gets 4 times
  # that variance (twice the standard deviation) to cover the bias and gating irregularity.
  alpha1: 0.006
  alpha2: 0.0024
  alpha3: 0.006
  alpha4: 0.00015
