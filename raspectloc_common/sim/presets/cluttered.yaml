# paper plus unmapped clutter: boxes and cylinders (0.2-0.6 m) with spectra absent from the map.
base: paper
description: "cluttered: paper + 40 unmapped obstacles with unknown spectra"
clutter:
  count: 40
  min_size_m: 0.2
  max_size_m: 0.6
  clearance_m: 0.6               # from every truth pose
  max_distance_m: 5.0            # centres near the path, where the probe sees them
  spacing_m: 0.2
