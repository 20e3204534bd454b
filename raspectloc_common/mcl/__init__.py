"""Material-aware Monte-Carlo localisation engine (no Zenoh).

Members:
- ``motion``: odometry motion model (Thrun's sample_motion_model_odometry, variance form).
"""
