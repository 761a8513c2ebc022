"""Vehicle adapters: the follower commands any of them through `Vehicle`."""

from fan_core.vehicle.base import Vehicle, VehicleError

__all__ = ["Vehicle", "VehicleError"]
