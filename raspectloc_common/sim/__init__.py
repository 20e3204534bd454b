"""Simulator of the robot's sensors, library code the simulated services reuse (no Zenoh).

It casts rays in a WORLD (the map itself by default, or a world folder: ``raspectloc_common.
world``) and imports nothing of the filter (``raspectloc_common.mcl``; a test checks it).

Members:
- ``odometry``: ``SimOdometryParams``, ``simulate_odometry(truth, params, rng)``: noisy,
  drifting odometry from a truth trajectory: ``segment`` (rate independent noise per fixed
  amount of motion, in the variance form of Thrun's odometry model, the paper preset's
  idealisation) or ``wheel`` (``wheel_odometry``: a differential drive with encoder ticks,
  wheel radius and track errors, slip and speed-dependent noise).
- ``probe``: ``ProbePhysicsParams`` (+ ``FluorescenceParams``), ``ProbeSimulator(world_map,
  params, instrument=None, ...).read(poses, bearings, rng, with_ranges, stamps) ->
  ProbeReadings``: ray cast and synthesise raw counts, from the world's library (1/r^2 signal,
  fluorescence, dark current, shot and read noise, cosmic rays, clipping) or through the
  ``instrument`` model from raw reference spectra; ``preprocess_readings(readings, preprocessor)``.
- ``instrument``: ``InstrumentParams``, ``InstrumentSimulator``: a CCD Raman spectrometer (line
  shape, pixel axis and its calibration error, response, cross-sections, fluorescence, noise).
- ``lidar``: ``LidarParams``, ``LidarSimulator``: a 2-D lidar cast in the world.
- ``clutter``: ``ClutterParams``, ``place_clutter(map, truth_xy, params, rng) -> ClutterResult``:
  unmapped obstacles with spectra absent from the map's library; ``clutter_spectra``.
- ``presets``: ``SimPreset``, ``ScanParams``, ``ProbeClockParams``, ``MountParams``,
  ``load_preset(name_or_path)``, ``preset_names()``; built-in YAML presets ``paper``,
  ``cluttered``, ``probe36``, ``field``.
- ``scenario``: ``Scenario.build(map, truth, preset, seed, with_ranges, world)``: odometry, scan
  schedule (``ScanSchedule``), clutter, and ``scan(i)`` / ``lidar_scan(i)`` synthesised lazily
  and repeatably.
"""
