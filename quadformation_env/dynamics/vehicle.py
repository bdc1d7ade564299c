"""Vehicle parameters: mass, inertia and actuator limits of one quadrotor.

A swarm is a tuple of :class:`VehicleParams`, one per vehicle, so heterogeneous swarms need
nothing special. :func:`stack_vehicles` turns such a tuple into the ``(N, ...)`` arrays the
kernels read; the env broadcasts them to ``(B, N, ...)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

GRAVITY = 9.8
"""Gravitational acceleration in m/s^2 (the paper's value). Gravity is ``-GRAVITY e3`` (ENU)."""


def _diag3(values: tuple[float, float, float]) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(values[i]) if i == j else 0.0 for j in range(3)) for i in range(3))


@dataclass(frozen=True)
class VehicleParams:
    """Rigid-body and actuator parameters of one quadrotor (SI units).

    Attributes:
        mass: Mass ``m`` in kg, > 0.
        inertia: Inertia ``J`` about the centre of mass in body axes, kg m^2, a symmetric
            positive-definite 3x3 matrix given as nested tuples (row-major).
        f_max: Upper collective-thrust limit in N; must exceed the hover thrust ``m g``.
        tau_max: Per-axis body-torque limits ``(tau_x, tau_y, tau_z)`` in N m, > 0.
        name: Label used in logs.
    """

    mass: float = 8.2
    inertia: tuple[tuple[float, ...], ...] = field(default_factory=lambda: _diag3((0.18, 0.34, 0.28)))
    f_max: float = 2.0 * 8.2 * GRAVITY
    tau_max: tuple[float, float, float] = (500.0, 500.0, 500.0)
    name: str = "paper"

    def __post_init__(self) -> None:
        if not np.isfinite(self.mass) or self.mass <= 0:
            raise ValueError(f"VehicleParams.mass must be a positive number of kg, got {self.mass!r}")
        j = np.asarray(self.inertia, dtype=np.float64)
        if j.shape != (3, 3):
            raise ValueError(f"VehicleParams.inertia must be a 3x3 matrix (nested tuples), got shape {j.shape}")
        if not np.allclose(j, j.T, atol=1e-12) or not np.all(np.isfinite(j)):
            raise ValueError("VehicleParams.inertia must be a finite symmetric matrix")
        eig = np.linalg.eigvalsh(j)
        if eig.min() <= 0:
            raise ValueError(
                f"VehicleParams.inertia must be positive definite (eigenvalues {eig.round(6).tolist()} kg m^2); "
                "use positive principal moments"
            )
        hover = self.mass * GRAVITY
        if not self.f_max > hover:
            raise ValueError(
                f"VehicleParams.f_max = {self.f_max!r} N is not above the hover thrust m g = {hover:.3f} N "
                f"of a {self.mass} kg vehicle; raise f_max (the paper's expert assumes 2 m g)"
            )
        tau = np.asarray(self.tau_max, dtype=np.float64)
        if tau.shape != (3,) or not np.all(tau > 0) or not np.all(np.isfinite(tau)):
            raise ValueError(f"VehicleParams.tau_max must be three positive torques in N m, got {self.tau_max!r}")

    @classmethod
    def diagonal(cls, mass: float, inertia_diag: tuple[float, float, float], **kwargs) -> VehicleParams:
        """A vehicle with principal inertia ``diag(inertia_diag)``; other fields by keyword."""
        kwargs.setdefault("f_max", 2.0 * mass * GRAVITY)
        return cls(mass=mass, inertia=_diag3(inertia_diag), **kwargs)

    @property
    def hover_thrust(self) -> float:
        """``m g`` in N."""
        return self.mass * GRAVITY


PAPER_VEHICLE = VehicleParams()
"""The paper's vehicle (Section 6): m = 8.2 kg, J = diag(0.18, 0.34, 0.28) kg m^2.

The paper gives no actuator limits. ``f_max = 2 m g`` is ``controller.md`` §5.5's value; the
torque limit of 500 N m per axis is above the expert's measured peak (about 390 N m in the
first milliseconds from the paper's 75-82 degree initial tilts, ``controller.md`` §12.1), so
the paper's scenario runs unsaturated as in the paper.
"""


def stack_vehicles(vehicles: tuple[VehicleParams, ...]) -> dict[str, np.ndarray]:
    """Per-vehicle arrays for the kernels.

    Returns:
        ``mass (N,)``, ``inertia (N, 3, 3)``, ``inertia_inv (N, 3, 3)``, ``f_max (N,)``,
        ``tau_max (N, 3)``, all float64 and C-contiguous.
    """
    inertia = np.array([v.inertia for v in vehicles], dtype=np.float64)
    return {
        "mass": np.array([v.mass for v in vehicles], dtype=np.float64),
        "inertia": inertia,
        "inertia_inv": np.ascontiguousarray(np.linalg.inv(inertia)),
        "f_max": np.array([v.f_max for v in vehicles], dtype=np.float64),
        "tau_max": np.array([v.tau_max for v in vehicles], dtype=np.float64),
    }


def action_to_wrench(action: np.ndarray, f_max: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    """The normalised action map: ``(..., 4)`` in ``[-1, 1]`` -> physical wrench ``(..., 4)``.

    ``f = (a_0 + 1) / 2 * f_max`` (N) and ``tau_k = a_k * tau_max_k`` (N m, body axes);
    ``f_max`` has the action's leading shape, ``tau_max`` that plus ``(3,)``.
    """
    w = np.empty(np.shape(action), dtype=np.float64)
    w[..., 0] = 0.5 * (action[..., 0] + 1.0) * f_max
    w[..., 1:] = action[..., 1:] * tau_max
    return w


def wrench_to_action(wrench: np.ndarray, f_max: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    """Inverse of :func:`action_to_wrench` (not clipped)."""
    a = np.empty(np.shape(wrench), dtype=np.float64)
    a[..., 0] = 2.0 * wrench[..., 0] / f_max - 1.0
    a[..., 1:] = wrench[..., 1:] / tau_max
    return a
