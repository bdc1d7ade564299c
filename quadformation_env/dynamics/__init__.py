"""Layer 1: the rigid-body model of a quadrotor swarm, batched over (B swarms, N vehicles).

Pure numpy set-up code and one numba-compiled integrator; no Gymnasium import.
"""

from .disturbances import (
    NO_DISTURBANCE,
    Disturbance,
    FunctionDisturbance,
    SinusoidalDisturbance,
    ZeroDisturbance,
    paper_wind,
)
from .rigid_body import STATE_SIZE, funnel_bounds, integrate, pack_state
from .rotations import (
    euler_zyx_to_rotation,
    quaternion_to_rotation,
    rotation_to_euler_zyx,
    rotation_to_quaternion,
    skew,
    so3_exp,
    tilt_angle,
)
from .vehicle import GRAVITY, PAPER_VEHICLE, VehicleParams, action_to_wrench, stack_vehicles, wrench_to_action

__all__ = [
    "GRAVITY",
    "NO_DISTURBANCE",
    "PAPER_VEHICLE",
    "STATE_SIZE",
    "Disturbance",
    "action_to_wrench",
    "wrench_to_action",
    "FunctionDisturbance",
    "SinusoidalDisturbance",
    "VehicleParams",
    "ZeroDisturbance",
    "euler_zyx_to_rotation",
    "funnel_bounds",
    "integrate",
    "pack_state",
    "paper_wind",
    "quaternion_to_rotation",
    "rotation_to_euler_zyx",
    "rotation_to_quaternion",
    "skew",
    "so3_exp",
    "stack_vehicles",
    "tilt_angle",
]
