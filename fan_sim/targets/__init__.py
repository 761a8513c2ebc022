"""Kinematic target motion (paths with speed profiles, hand-moved bursts)."""

from fan_sim.targets.motion import (
    BurstsTrajectory,
    PathTrajectory,
    StillTrajectory,
    Trajectory,
    make_trajectory,
)

__all__ = ["BurstsTrajectory", "PathTrajectory", "StillTrajectory", "Trajectory",
           "make_trajectory"]
