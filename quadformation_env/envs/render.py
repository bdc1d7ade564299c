"""Matplotlib 3D rendering of one swarm: vehicles, edges, target, trails; MP4 videos of rollouts.

Edges are coloured by their funnel status (:func:`funnel_margin`, :func:`edge_status`): green
inside the funnel, orange near a wall (closer than a quarter of the funnel's final half-width,
2.5 cm in ``"paper"``), red outside it; a legend on every frame says so and explains the
markers. The camera is fixed for the whole episode: the axes limits are computed once (at
reset, from the initial positions and the target's path over the episode, or from a whole
logged trajectory) with equal scale on the three axes, so a video does not jump. Frames after
the first are drawn by blitting the moving artists over the saved static background.
matplotlib and imageio are imported lazily (the ``viz`` extra).

>>> from quadformation_env import make_scenario
>>> from quadformation_env.envs.render import write_video
>>> from quadformation_env.harness.evaluation import run_expert
>>> run = run_expert("paper", duration=10.0)                                         # doctest: +SKIP
>>> write_video("paper.mp4", make_scenario("paper"), run.t, run.pos, run.rot, run.target_pos)  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from gymnasium.error import DependencyNotInstalled

from ..dynamics import quaternion_to_rotation
from ..scenarios import Scenario

__all__ = ["SwarmRenderer", "edge_legend", "edge_status", "final_half_width", "frame_indices", "funnel_margin",
           "scene_limits", "write_video"]

NEAR_WALL = 0.25
"""An edge whose length is closer to a funnel wall than this fraction of the funnel's final
half-width (:func:`final_half_width`; 2.5 cm in ``"paper"``) is drawn as "near a wall"."""
VIDEO_FPS = 25
"""Frame rate of :func:`write_video`: one frame every 40 ms of simulated time (real time)."""


def funnel_margin(scenario: Scenario, t, pos) -> np.ndarray:
    """Distance (m) of every edge's length ``r = |p_i - p_j|`` to the nearer funnel wall,
    ``min(r - sqrt(d^2 + L(t)), sqrt(d^2 + U(t)) - r)``: the env's ``margin_funnel`` per edge,
    negative outside the funnel. ``t`` ``(T,)`` and ``pos`` ``(T, N, 3)`` give ``(T, E)``; a
    scalar ``t`` and ``(N, 3)`` give ``(E,)``."""
    t = np.asarray(t, dtype=np.float64)
    pos = np.asarray(pos, dtype=np.float64)
    edges = np.asarray(scenario.graph.edges, dtype=np.int64).reshape(-1, 2)
    d2 = np.asarray(scenario.graph.distances, dtype=np.float64) ** 2
    lo, up = (np.asarray(b, dtype=np.float64)[..., None] for b in scenario.funnel.bounds(t))
    r = np.linalg.norm(pos[..., edges[:, 0], :] - pos[..., edges[:, 1], :], axis=-1)
    return np.minimum(r - np.sqrt(np.maximum(d2 + lo, 0.0)), np.sqrt(d2 + up) - r)


def final_half_width(scenario: Scenario) -> float:
    """Half the funnel's width in edge length once it has closed (``t -> inf``), smallest over the
    edges, m: the largest margin an edge can keep in the steady state (0.1 m in ``"paper"``)."""
    f = scenario.funnel
    d2 = np.asarray(scenario.graph.distances, dtype=np.float64) ** 2
    return float(np.min(0.5 * (np.sqrt(d2 + f.U_inf) - np.sqrt(d2 - f.L_inf))))


def edge_legend(scenario: Scenario) -> tuple[tuple[str, str], ...]:
    """Colour and legend text of the three edge states of :func:`edge_status`: inside the funnel,
    near a wall, outside."""
    near = NEAR_WALL * final_half_width(scenario)
    return (("tab:green", "edge inside the funnel"),
            ("tab:orange", f"edge within {100 * near:.2g} cm of a funnel wall"),
            ("tab:red", "edge outside the funnel"))


def edge_status(scenario: Scenario, margin: np.ndarray) -> np.ndarray:
    """Index into :func:`edge_legend` of each funnel margin (m, :func:`funnel_margin`)."""
    near = NEAR_WALL * final_half_width(scenario)
    return np.where(margin <= 0.0, 2, np.where(margin < near, 1, 0))


def scene_limits(points: np.ndarray, margin: float = 1.0) -> np.ndarray:
    """``(3, 2)`` axes limits around ``points`` (any shape ``(..., 3)``, NaNs ignored), ``margin``
    metres wider on every side."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    lo, hi = p.min(0) - margin, p.max(0) + margin
    return np.stack([lo, hi], axis=1)


def frame_indices(t: np.ndarray, rate: float) -> np.ndarray:
    """Indices of the samples of ``t`` (increasing, s) nearest to ``0, 1/rate, 2/rate, ...`` up to its
    end, so that one frame per index plays the rollout in real time at ``rate`` frames per second."""
    t = np.asarray(t, dtype=np.float64)
    if t.size == 0:
        return np.zeros(0, dtype=np.int64)
    times = t[0] + np.arange(int(np.floor((t[-1] - t[0]) * rate + 1e-9)) + 1) / rate
    idx = np.clip(np.searchsorted(t, times), 0, len(t) - 1)
    prev = np.clip(idx - 1, 0, len(t) - 1)
    return np.where(np.abs(t[prev] - times) <= np.abs(t[idx] - times), prev, idx)


class SwarmRenderer:
    """A fixed-camera 3D view of one swarm; ``draw(core)`` (row 0 of a core) or ``draw_state(...)``
    returns an ``(H, W, 3)`` uint8 frame (``None`` in human mode)."""

    def __init__(self, scenario: Scenario, human: bool = False, trail: float = 3.0, size: tuple = (6.4, 4.8)) -> None:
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
        self.trail = float(trail)  # s of trail behind every vehicle and the target
        self.fig = plt.figure(figsize=size, dpi=100)
        self.ax = self.fig.add_subplot(projection="3d", computed_zorder=False)
        self.limits: np.ndarray | None = None
        self._artists: dict | None = None
        self._background = None  # the static part of a frame (rgb_array: the moving artists are blitted over it)
        self._background_limits: np.ndarray | None = None
        self.reset()

    # -- state ---------------------------------------------------------------------------------
    def reset(self, core=None) -> None:
        """Forget the trails; with ``core``, fix the camera for its episode (:meth:`episode_limits`)."""
        self.history: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.limits = None if core is None else self.episode_limits(core.x[0, :, 0:3])

    def episode_limits(self, positions: np.ndarray) -> np.ndarray:
        """Limits covering ``positions`` (the vehicles at reset) and the target over the whole
        episode, with a margin of the formation's largest edge plus 1 m."""
        sc = self.scenario
        path = sc.target.position(np.linspace(0.0, sc.duration, 400))
        return scene_limits(np.concatenate([np.reshape(positions, (-1, 3)), path]),
                            margin=float(max(sc.graph.distances, default=1.0)) + 1.0)

    def set_limits(self, limits: np.ndarray) -> None:
        """Fix the camera to ``limits`` (``(3, 2)``, e.g. :func:`scene_limits` of a whole trajectory)."""
        self.limits = np.asarray(limits, dtype=np.float64)

    def record(self, core) -> None:
        """Append the current state of swarm 0 of ``core`` to the trails."""
        self.record_state(float(core.t[0]), core.x[0, :, 0:3])

    def record_state(self, t: float, pos: np.ndarray, target: np.ndarray | None = None) -> None:
        """Append positions ``pos`` ``(N, 3)`` (and the target's, default the scenario's) at time ``t``."""
        tp = self.scenario.target.position(t) if target is None else target
        self.history.append((float(t), np.array(pos, dtype=np.float64), np.array(tp, dtype=np.float64)))
        while self.history and self.history[0][0] < t - self.trail:
            self.history.pop(0)

    # -- drawing -------------------------------------------------------------------------------
    def _build(self) -> dict:
        """The artists, made once and updated every frame (so the legend and camera stay put)."""
        from matplotlib.lines import Line2D

        sc, ax = self.scenario, self.ax
        ax.cla()
        nan3 = ([np.nan], [np.nan], [np.nan])
        moving = not self.human  # drawn over a saved background (fast); human mode redraws the whole figure

        def line(**kw):
            return ax.plot(*nan3, animated=moving, **kw)[0]

        arts = {  # in drawing order
            "trails": [line(color="0.6", lw=0.7) for _ in range(sc.n)],
            "target_trail": line(color="tab:purple", lw=0.9, ls="--"),
            "edges": [line(lw=1.8) for _ in range(len(sc.graph.edges))],
            "axes": [line(color="k", lw=0.9) for _ in range(sc.n)],
            "followers": line(ls="none", marker="o", ms=5, color="tab:blue"),
            "leader": line(ls="none", marker="o", ms=7, color="tab:red"),
            "target": line(ls="none", marker="*", ms=12, color="tab:purple", mec="k", mew=0.5),
            "time": self.fig.text(0.62, 0.95, "", ha="center", fontsize=9, animated=moving),
        }
        ax.set_xlabel("x (east) [m]", fontsize=8)
        ax.set_ylabel("y (north) [m]", fontsize=8)
        ax.set_zlabel("z (up) [m]", fontsize=8)
        ax.tick_params(labelsize=7)
        self._edge_colours = [c for c, _ in edge_legend(sc)]
        handles = [Line2D([], [], color=c, lw=1.8, label=text) for c, text in edge_legend(sc)]
        handles += [
            Line2D([], [], ls="none", marker="o", ms=5, color="tab:blue", label="follower"),
            Line2D([], [], ls="none", marker="o", ms=7, color="tab:red", label="leader"),
            Line2D([], [], color="k", lw=0.9, label="thrust axis b3"),
            Line2D([], [], color="0.6", lw=0.7, label=f"trail ({self.trail:g} s)"),
            Line2D([], [], ls="none", marker="*", ms=10, color="tab:purple", mec="k", mew=0.5, label="target"),
            Line2D([], [], color="tab:purple", lw=0.9, ls="--", label="target trail"),
        ]
        self.fig.legend(handles=handles, loc="upper left", fontsize=6.5, framealpha=0.85)
        self.fig.subplots_adjust(left=0.0, right=1.0, bottom=0.02, top=0.93)
        return arts

    def draw(self, core) -> np.ndarray | None:
        """Draw swarm 0 of ``core`` as it is now."""
        return self.draw_state(float(core.t[0]), core.x[0, :, 0:3], quaternion_to_rotation(core.x[0, :, 6:10]))

    def draw_state(self, t: float, pos: np.ndarray, rot: np.ndarray | None = None,
                   target: np.ndarray | None = None) -> np.ndarray | None:
        """Draw the swarm at time ``t``: positions ``pos`` ``(N, 3)``, rotations ``rot`` ``(N, 3, 3)``
        (body to world; their thrust axes are drawn when given) and the target's position (default
        the scenario's). The trails are those recorded so far."""
        sc = self.scenario
        if self.limits is None:
            self.limits = self.episode_limits(pos)
        if self._artists is None:
            self._artists = self._build()
        arts = self._artists
        lim, ax, canvas = self.limits, self.ax, self.fig.canvas
        if self._background_limits is None or not np.array_equal(lim, self._background_limits):
            for setter, (a, b) in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), lim, strict=True):
                setter(a, b)
            ax.set_box_aspect(lim[:, 1] - lim[:, 0])  # equal scale: 1 m is as long on every axis
            self._background_limits = lim.copy()
            self._background = None
        pos = np.asarray(pos, dtype=np.float64)
        status = edge_status(sc, funnel_margin(sc, t, pos))
        for line, (i, j), s in zip(arts["edges"], sc.graph.edges, status, strict=True):
            line.set_data_3d(*np.stack([pos[i], pos[j]]).T)
            line.set_color(self._edge_colours[s])
        if self.history:
            hist = np.stack([h[1] for h in self.history])
            for i, line in enumerate(arts["trails"]):
                line.set_data_3d(*hist[:, i].T)
            arts["target_trail"].set_data_3d(*np.stack([h[2] for h in self.history]).T)
        arm = 0.3 * min(sc.graph.distances)
        for i, line in enumerate(arts["axes"]):
            seg = np.full((2, 3), np.nan) if rot is None else np.stack([pos[i], pos[i] + arm * rot[i][:, 2]])
            line.set_data_3d(*seg.T)
        followers = pos[[i for i in range(sc.n) if i != sc.leader]]
        arts["followers"].set_data_3d(*followers.T)
        arts["leader"].set_data_3d(*pos[[sc.leader]].T)
        tp = sc.target.position(t) if target is None else np.asarray(target)
        arts["target"].set_data_3d(*np.reshape(tp, (3, 1)))
        arts["time"].set_text(f"{sc.name}   t = {t:6.2f} s")
        if self.human:
            canvas.draw_idle()
            self._plt.pause(0.001)
            return None
        if self._background is None:  # the axes, panes, ticks and legend: drawn once per camera
            canvas.draw()
            self._background = canvas.copy_from_bbox(self.fig.bbox)
        canvas.restore_region(self._background)
        for a in arts.values():
            for artist in a if isinstance(a, list) else [a]:
                (self.fig if artist is arts["time"] else ax).draw_artist(artist)
        buf = np.asarray(canvas.buffer_rgba())
        return buf[..., :3].copy()

    def close(self) -> None:
        self._plt.close(self.fig)


def write_video(path: str, scenario: Scenario, t: np.ndarray, pos: np.ndarray, rot: np.ndarray | None = None,
                target: np.ndarray | None = None, *, fps: int = VIDEO_FPS,
                progress: Callable[[float, float], None] | None = None) -> tuple[str, int]:
    """Write an MP4 (H.264, imageio's ffmpeg plugin) of a logged rollout in real time at ``fps``.

    ``t`` ``(T,)`` s, ``pos`` ``(T, N, 3)``, optional ``rot`` ``(T, N, 3, 3)`` and ``target``
    ``(T, 3)`` (default: the scenario's target). Samples after the last finite one (an episode
    that ended early) are left out. The camera covers the whole trajectory. ``progress(t, t_end)``
    is called after each frame with its simulated time (a
    :class:`~quadformation_env.harness.progress.SimTimeBar`). Returns the path and the number of frames.
    """
    try:
        import imageio.v2 as imageio
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise DependencyNotInstalled('videos need imageio: pip install "quadformation_env[viz]"') from exc
    t, pos = np.asarray(t, dtype=np.float64), np.asarray(pos, dtype=np.float64)
    finite = np.flatnonzero(np.all(np.isfinite(pos), axis=(1, 2)))
    end = finite[-1] + 1 if finite.size else 0
    idx = frame_indices(t[:end], fps)
    if target is None:
        target = scenario.target.position(t)
    renderer = SwarmRenderer(scenario)
    renderer.set_limits(scene_limits(np.concatenate([pos[:end].reshape(-1, 3), target[:end]]),
                                     margin=0.5 * float(max(scenario.graph.distances, default=1.0)) + 0.5))
    try:
        with imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", quality=7,
                                macro_block_size=16, ffmpeg_log_level="error") as writer:
            for i in idx:
                renderer.record_state(t[i], pos[i], target[i])
                writer.append_data(renderer.draw_state(t[i], pos[i], None if rot is None else rot[i], target[i]))
                if progress is not None:
                    progress(t[i], t[idx[-1]])
    finally:
        renderer.close()
    return str(path), len(idx)
