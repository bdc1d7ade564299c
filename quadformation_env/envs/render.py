"""Matplotlib 3D rendering of one swarm (row 0 of the core): vehicles, edges, target, trails.

Edges are coloured by their constraint status: green inside the funnel, orange within 10 %
of a wall, red outside it. matplotlib is imported lazily (the ``viz`` extra).
"""

from __future__ import annotations

import numpy as np
from gymnasium.error import DependencyNotInstalled

from ..dynamics import quaternion_to_rotation
from ..scenarios import Scenario


class SwarmRenderer:
    """Keeps trails and a figure; ``draw(core)`` returns an ``(H, W, 3)`` uint8 frame."""

    def __init__(self, scenario: Scenario, human: bool = False, trail: int = 400, size: tuple = (6.4, 4.8)) -> None:
        try:
            import matplotlib

            if not human:
                matplotlib.use("Agg", force=False)
            import matplotlib.pyplot as plt
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise DependencyNotInstalled('rendering needs matplotlib: pip install "quadformation_env[viz]"') from exc
        self._plt = plt
        self.scenario = scenario
        self.human = human
        self.trail = trail
        self.fig = plt.figure(figsize=size, dpi=100)
        self.ax = self.fig.add_subplot(projection="3d")
        self.reset()

    def reset(self) -> None:
        self.history: list[np.ndarray] = []
        self.target_history: list[np.ndarray] = []

    def record(self, core) -> None:
        """Append the current positions of swarm 0 to the trails."""
        self.history.append(core.x[0, :, 0:3].copy())
        self.target_history.append(self.scenario.target.position(core.t[0]))
        if len(self.history) > self.trail:
            self.history.pop(0)
            self.target_history.pop(0)

    def draw(self, core) -> np.ndarray | None:
        sc = self.scenario
        ax = self.ax
        ax.cla()
        pos = core.x[0, :, 0:3]
        rot = quaternion_to_rotation(core.x[0, :, 6:10])
        t = core.t[0]
        lo, up = sc.funnel.bounds(t)
        for e, (i, j) in enumerate(sc.graph.edges):
            d = sc.graph.distances[e]
            ell = float(np.sum((pos[i] - pos[j]) ** 2) - d * d)
            width = up - lo
            if not lo < ell < up:
                colour = "tab:red"
            elif min(ell - lo, up - ell) < 0.1 * width:
                colour = "tab:orange"
            else:
                colour = "tab:green"
            ax.plot(*np.stack([pos[i], pos[j]]).T, color=colour, lw=1.5)
        if self.history:
            hist = np.stack(self.history)
            for i in range(sc.n):
                ax.plot(*hist[:, i].T, color="0.6", lw=0.6)
            th = np.stack(self.target_history)
            ax.plot(*th.T, color="tab:purple", lw=0.8, ls="--")
        arm = 0.3 * min(sc.graph.distances)
        for i in range(sc.n):
            colour = "tab:red" if i == sc.leader else "tab:blue"
            ax.scatter(*pos[i], color=colour, s=25)
            ax.plot(*np.stack([pos[i], pos[i] + arm * rot[i][:, 2]]).T, color="k", lw=0.8)
        tp = sc.target.position(t)
        ax.scatter(*tp, marker="*", color="tab:purple", s=80)
        centre = pos.mean(0)
        span = max(2.0, float(np.abs(pos - centre).max()) * 1.2)
        for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=True):
            setter(c - span, c + span)
        ax.set_xlabel("x E [m]")
        ax.set_ylabel("y N [m]")
        ax.set_zlabel("z U [m]")
        ax.set_title(f"{sc.name}  t = {t:.2f} s")
        self.fig.canvas.draw()
        if self.human:
            self._plt.pause(0.001)
            return None
        buf = np.asarray(self.fig.canvas.buffer_rgba())
        return buf[..., :3].copy()

    def close(self) -> None:
        self._plt.close(self.fig)
