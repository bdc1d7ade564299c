"""Target trajectories: analytic position and velocity of the moving target, world frame (ENU, m).

Nobody in the swarm knows the target's velocity: agents only measure its relative position
(``obs_layout.TARGET``), and the expert estimates the velocity (``controller.md`` §5.2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TARGET_KINDS = ("eq69", "circle", "figure8", "stationary")


@dataclass(frozen=True)
class Target:
    """A smooth target trajectory ``p_T(t)``.

    ``"eq69"`` and ``"circle"`` (the same family; ``eq69`` fixes the paper's numbers)::

        p_T(t) = c + [r sin(w t), r (1 - cos(w t)), h (1 - exp(-lam t)) + A_z sin(w_z t)]

    ``"figure8"``: ``c + [r sin(w t), (r / 2) sin(2 w t), h (1 - exp(-lam t)) + A_z sin(w_z t)]``.
    ``"stationary"``: ``c``.

    The paper's eq. (69), read in ENU (``controller.md`` §1), is
    ``[2 sin 0.3t, 2 - 2 cos 0.3t, 10 - 10 e^{-0.4 t}]``: a climbing circle.

    Attributes:
        kind: One of ``TARGET_KINDS``.
        radius: ``r`` in m. omega: ``w`` in rad/s. height: ``h`` in m, climb_rate: ``lam`` in 1/s.
        vertical_amp: ``A_z`` in m. vertical_omega: ``w_z`` in rad/s.
        center: ``c`` in m, world frame.
    """

    kind: str = "eq69"
    radius: float = 2.0
    omega: float = 0.3
    height: float = 10.0
    climb_rate: float = 0.4
    vertical_amp: float = 0.0
    vertical_omega: float = 0.0
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.kind not in TARGET_KINDS:
            raise ValueError(f"Target.kind must be one of {TARGET_KINDS}, got {self.kind!r}")
        for name in ("radius", "omega", "height", "climb_rate", "vertical_amp", "vertical_omega"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"Target.{name} must be finite")
        if self.radius < 0 or self.climb_rate < 0:
            raise ValueError("Target.radius and Target.climb_rate must be non-negative")
        if len(self.center) != 3:
            raise ValueError("Target.center needs 3 coordinates")

    def position(self, t: np.ndarray) -> np.ndarray:
        """``p_T(t)``, shape ``(...) -> (..., 3)``, m."""
        t = np.asarray(t, dtype=np.float64)
        p = np.zeros(t.shape + (3,))
        if self.kind != "stationary":
            r, w = self.radius, self.omega
            p[..., 0] = r * np.sin(w * t)
            p[..., 1] = r * (1.0 - np.cos(w * t)) if self.kind != "figure8" else 0.5 * r * np.sin(2 * w * t)
            p[..., 2] = self.height * (1.0 - np.exp(-self.climb_rate * t)) + self.vertical_amp * np.sin(
                self.vertical_omega * t
            )
        return p + np.asarray(self.center, dtype=np.float64)

    def velocity(self, t: np.ndarray) -> np.ndarray:
        """``d p_T / dt``, shape ``(...) -> (..., 3)``, m/s."""
        t = np.asarray(t, dtype=np.float64)
        v = np.zeros(t.shape + (3,))
        if self.kind != "stationary":
            r, w = self.radius, self.omega
            v[..., 0] = r * w * np.cos(w * t)
            v[..., 1] = r * w * np.sin(w * t) if self.kind != "figure8" else r * w * np.cos(2 * w * t)
            v[..., 2] = self.height * self.climb_rate * np.exp(-self.climb_rate * t) + (
                self.vertical_amp * self.vertical_omega * np.cos(self.vertical_omega * t)
            )
        return v
