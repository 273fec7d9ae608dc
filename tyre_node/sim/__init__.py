"""The embedded vehicle simulator: the stand-in for CarSim / CarMaker.

A planar four-wheel vehicle (`vehicle`), a "real" tyre that differs from the node's in
documented ways (`plant`), standard driving manoeuvres (`maneuvers`) and a fixed-step loop
(`integrator`) are pure numpy. `publisher` (rclpy) publishes the run on the node's topics.

Offline use (no ROS):

    from tyre_node.sim import simulate
    run = simulate("step_steer", duration=5.0, rate=100.0, seed=1)
    run.channel("slip_angle")      # (N, 4) rad, wheels fl, fr, rl, rr
    run.force("Fy")                # (N, 4) N, measured reference (with sensor noise)
"""
from tyre_node.contract import WHEELS
from tyre_node.sim.integrator import ALL_CHANNELS, SimResult, Simulator, simulate
from tyre_node.sim.maneuvers import MANEUVERS, describe_maneuvers, make_maneuver
from tyre_node.sim.plant import DEFAULT_SCALING, ROADS, FrictionMap, FrictionZone, PlantConfig
from tyre_node.sim.vehicle import VehicleParams

__all__ = ["ALL_CHANNELS", "DEFAULT_SCALING", "MANEUVERS", "ROADS", "WHEELS", "FrictionMap", "FrictionZone",
           "PlantConfig", "SimResult", "Simulator", "VehicleParams", "describe_maneuvers", "make_maneuver",
           "simulate"]
