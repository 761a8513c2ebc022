"""fan_core: detection, tracking, re-detection and visual servoing that fly the vehicle.

This package runs on hardware. It never imports mujoco, fan_sim or sitl.
"""
