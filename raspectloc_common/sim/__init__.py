"""Simulator of the robot's sensors, library code the simulated services reuse (no Zenoh).

Members:
- ``odometry``: ``SimOdometryParams``, ``simulate_odometry(truth, params, rng)``: noisy,
  drifting wheel odometry from a truth trajectory, rate independent (noise per fixed amount
  of motion, drawn from the odometry motion model).
- ``probe``: ``ProbePhysicsParams`` (+ ``FluorescenceParams``), ``ProbeSimulator(world_map,
  params).read(poses, bearings, rng, with_ranges, stamps) -> ProbeReadings``: ray cast and
  synthesise raw counts (1/r^2 signal, fluorescence, dark current, shot and read noise,
  cosmic rays, clipping); ``preprocess_readings(readings, preprocessor)``.
- ``clutter``: ``ClutterParams``, ``place_clutter(map, truth_xy, params, rng) -> ClutterResult``:
  unmapped obstacles with spectra absent from the map's library; ``clutter_spectra``.
- ``presets``: ``SimPreset``, ``ScanParams``, ``load_preset(name_or_path)``,
  ``preset_names()``; built-in YAML presets ``paper``, ``cluttered``, ``probe36``.
- ``scenario``: ``Scenario.build(map, truth, preset, seed, with_ranges)``: odometry, scan
  schedule (``ScanSchedule``), clutter, and ``scan(i)`` synthesised lazily and repeatably.
"""
