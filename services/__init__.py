"""RaSpectLoc services and command-line tools.

One package per process (probe, odometry, localiser, recorder, supervisor, viewer) as they
land, plus ``tools`` (map, eval, localise and other offline commands) and ``cli`` (the
``raspectloc`` dispatcher). Services never import each other: they talk through Zenoh keys.
"""
