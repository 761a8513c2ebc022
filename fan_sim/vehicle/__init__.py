"""The in-process simulated quadrotor: parameters, mixer, cascaded controller, Vehicle."""

from fan_sim.vehicle.controller import CascadedController, ControllerGains
from fan_sim.vehicle.mixer import Mixer
from fan_sim.vehicle.params import QuadParams
from fan_sim.vehicle.sim_vehicle import SimVehicle, VehicleLimits

__all__ = ["CascadedController", "ControllerGains", "Mixer", "QuadParams", "SimVehicle",
           "VehicleLimits"]
