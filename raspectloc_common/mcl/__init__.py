"""Material-aware Monte-Carlo localisation engine (no Zenoh).

Members:
- ``motion``: odometry motion model (Thrun's sample_motion_model_odometry, variance form).
- ``observation``: a scan's readings as the sensor models see them; how sensor mounts place rays.
- ``readings``: matched readings and the bounded buffer that keeps gated scans' readings.
- ``lidar``: lidar scans as the range input (queue, subsampling, per-update choice).
"""
