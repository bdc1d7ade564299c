"""Layer 1: the rigid-body model of a quadrotor swarm, batched over (B swarms, N vehicles).

Pure numpy set-up code and the numba-compiled integrators (ideal actuators:
:func:`integrate`; with rotors, lag, latency, rate loop and wind: :func:`integrate_actuated`),
actuator models (``actuators``), wind (``wind``), the counter-based random streams (``rng``);
no Gymnasium import.
"""

from .actuators import MODE_CTBR, MODE_ROTOR, MODE_WRENCH, ROTOR_SPIN, Actuation, MotorModel, RateController
from .disturbances import (
    NO_DISTURBANCE,
    CompositeDisturbance,
    Disturbance,
    FunctionDisturbance,
    Push,
    SinusoidalDisturbance,
    ZeroDisturbance,
    paper_wind,
)
from .funnel import funnel_bounds
from .rigid_body import STATE_SIZE, integrate, integrate_actuated, pack_state
from .rotations import (
    euler_zyx_to_rotation,
    quaternion_to_rotation,
    rotation_to_euler_zyx,
    rotation_to_quaternion,
    skew,
    so3_exp,
    tilt_angle,
)
from .vehicle import (
    CRAZYFLIE,
    CRAZYFLIE_MOTOR,
    GRAVITY,
    PAPER_VEHICLE,
    VehicleParams,
    action_to_wrench,
    stack_vehicles,
    wrench_to_action,
)
from .wind import AIR_DENSITY, Wind, advance_gusts

__all__ = [
    "AIR_DENSITY",
    "CRAZYFLIE",
    "CRAZYFLIE_MOTOR",
    "MODE_CTBR",
    "MODE_ROTOR",
    "MODE_WRENCH",
    "ROTOR_SPIN",
    "Actuation",
    "CompositeDisturbance",
    "MotorModel",
    "Push",
    "RateController",
    "Wind",
    "advance_gusts",
    "integrate_actuated",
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
