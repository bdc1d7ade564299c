"""Matplotlib 3D rendering of one swarm: vehicles, edges, target, trails; MP4 videos of rollouts.

Edges are coloured by their funnel status (:func:`funnel_margin`, :func:`edge_status`): green
inside the funnel, orange near a wall (closer than a quarter of the funnel's final half-width,
2.5 cm in ``"paper"``), red outside it; a legend on every frame says so and explains the
markers. The env's camera (``render()``) is fixed for the whole episode: the axes limits are
computed once (at reset, from the initial positions and the target's path over the episode)
with equal scale on the three axes. A video (:func:`write_video`) follows the swarm instead: a
cube centred on the vehicles' centroid, as large as the formation's extent over a few seconds
around the frame (:func:`follow_limits`), so a 1 m formation fills the view once formed; a
target outside the view is drawn, hollow, where the line to it leaves the view, and the frame's
caption says how far it is. Frames under one camera are drawn by blitting the moving artists
over the saved static background.
matplotlib and imageio are imported lazily (the ``viz`` extra).

>>> from quadformation_env import make_scenario
>>> from quadformation_env.envs.render import write_video
>>> from quadformation_env.harness.evaluation import run_expert
>>> run = run_expert("paper", duration=10.0)                                         # doctest: +SKIP
>>> write_video("paper.mp4", make_scenario("paper"), run.t, run.pos, run.rot, run.target_pos)  # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np
from gymnasium.error import DependencyNotInstalled

from ..dynamics import quaternion_to_rotation
from ..scenarios import Scenario

__all__ = ["SwarmRenderer", "edge_legend", "edge_status", "final_half_width", "follow_limits", "frame_indices",
           "funnel_margin", "scene_limits", "video_limits", "write_video"]

NEAR_WALL = 0.25
"""An edge whose length is closer to a funnel wall than this fraction of the funnel's final
half-width (:func:`final_half_width`; 2.5 cm in ``"paper"``) is drawn as "near a wall"."""
VIDEO_FPS = 25
"""Frame rate of :func:`write_video`: one frame every 40 ms of simulated time (real time)."""
FOLLOW_WINDOW_S = 2.0
"""Half-length (s) of the window around each frame over which :func:`follow_limits` fits the formation."""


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


def frame_indices(t: np.ndarray, rate: float, include_last: bool = False) -> np.ndarray:
    """Indices of the samples of ``t`` (increasing, s) nearest to ``0, 1/rate, 2/rate, ...`` up to its
    end, so that one frame per index plays the rollout in real time at ``rate`` frames per second.
    ``include_last``: end with the last sample, appended where the last frame time falls before it
    (a 10 s log sampled every 2 ms ends at 9.998 s, after the frame at 9.9 s)."""
    t = np.asarray(t, dtype=np.float64)
    if t.size == 0:
        return np.zeros(0, dtype=np.int64)
    times = t[0] + np.arange(int(np.floor((t[-1] - t[0]) * rate + 1e-9)) + 1) / rate
    idx = np.clip(np.searchsorted(t, times), 0, len(t) - 1)
    prev = np.clip(idx - 1, 0, len(t) - 1)
    out = np.where(np.abs(t[prev] - times) <= np.abs(t[idx] - times), prev, idx)
    if include_last and out[-1] != len(t) - 1:
        out = np.append(out, len(t) - 1)
    return out


def follow_limits(t: np.ndarray, pos: np.ndarray, at: np.ndarray, *, window: float = FOLLOW_WINDOW_S,
                  margin: float = 1.0) -> np.ndarray:
    """``(F, 3, 2)`` camera limits of a camera that follows the swarm, for the frames at the sample
    indices ``at``: a cube (equal scale) centred on the vehicles' centroid at the frame, whose
    half-width is the largest distance of a vehicle from its centroid over the samples within
    ``window`` s of the frame, plus ``margin`` m. ``t`` ``(T,)`` s, ``pos`` ``(T, N, 3)`` m, finite."""
    t = np.asarray(t, dtype=np.float64)
    pos = np.asarray(pos, dtype=np.float64)
    at = np.asarray(at, dtype=np.int64)
    centre = pos.mean(axis=1)  # (T, 3)
    radius = np.linalg.norm(pos - centre[:, None], axis=-1).max(axis=1)  # (T,)
    lo = np.searchsorted(t, t[at] - window - 1e-9, side="left")
    hi = np.searchsorted(t, t[at] + window + 1e-9, side="right")
    half = np.array([radius[a:b].max() for a, b in zip(lo, hi, strict=True)]) + float(margin)
    c = centre[at]
    return np.stack([c - half[:, None], c + half[:, None]], axis=-1)


class SwarmRenderer:
    """A 3D view of one swarm; ``draw(core)`` (row 0 of a core) or ``draw_state(...)`` returns an
    ``(H, W, 3)`` uint8 frame (``None`` in human mode). The camera stays where :meth:`set_limits`
    (or :meth:`reset`) put it; ``follow=True`` is for a camera moved every frame
    (:func:`write_video`): trails and edges are cut at the view's box and the legend explains the
    mark of a target off view."""

    def __init__(self, scenario: Scenario, human: bool = False, trail: float = 3.0, size: tuple = (6.4, 4.8),
                 follow: bool = False) -> None:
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
        self.follow = bool(follow)  # the camera moves (write_video): a target off view is marked at the view's edge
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

        def line(clip: bool = False, **kw):
            # a moving camera leaves trails behind: cut at the view's box (the target is placed on it instead)
            return ax.plot(*nan3, animated=moving, **({"axlim_clip": True} if clip and self.follow else {}), **kw)[0]

        arts = {  # in drawing order
            "trails": [line(True, color="0.6", lw=0.7) for _ in range(sc.n)],
            "target_trail": line(True, color="tab:purple", lw=0.9, ls="--"),
            "edges": [line(True, lw=1.8) for _ in range(len(sc.graph.edges))],
            "axes": [line(True, color="k", lw=0.9) for _ in range(sc.n)],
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
        if self.follow:
            handles.append(Line2D([], [], ls="none", marker="*", ms=10, mfc="none", mec="tab:purple", mew=1.2,
                                  label="target off view: at the view's edge, towards it"))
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
        tp = np.reshape(sc.target.position(t) if target is None else np.asarray(target, dtype=np.float64), 3)
        shown, off = _in_view(tp, lim)
        arts["target"].set_data_3d(*np.reshape(shown, (3, 1)))
        arts["target"].set_markerfacecolor("none" if off else "tab:purple")
        arts["target"].set_markeredgecolor("tab:purple" if off else "k")
        caption = f"{sc.name}   t = {t:6.2f} s"
        if off:
            caption += f"   target off view, {np.linalg.norm(tp - lim.mean(axis=1)):.1f} m from the centre"
        arts["time"].set_text(caption)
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


def _in_view(p: np.ndarray, limits: np.ndarray) -> tuple[np.ndarray, bool]:
    """``p`` itself when it lies within ``limits`` ``(3, 2)``; else the point where the segment from the
    view's centre to ``p`` leaves the view, and True."""
    lo, hi = limits[:, 0], limits[:, 1]
    if np.all((p >= lo) & (p <= hi)):
        return p, False
    c, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    d = p - c
    with np.errstate(divide="ignore"):
        s = np.min(np.where(np.abs(d) > 0, half / np.abs(d), np.inf))
    return c + min(1.0, float(s)) * d, True


def video_limits(scenario: Scenario, t: np.ndarray, pos: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The camera of :func:`write_video` at the frames ``at`` (sample indices): :func:`follow_limits`
    with a margin of half the formation's largest edge plus 0.5 m. ``(F, 3, 2)``."""
    return follow_limits(t, pos, at, margin=0.5 * float(max(scenario.graph.distances, default=1.0)) + 0.5)


def finite_end(t: np.ndarray, pos: np.ndarray, what: str) -> int:
    """One past the last sample whose positions are all finite; a ValueError where there is none."""
    if pos.ndim != 3 or pos.shape[-1] != 3 or t.shape != pos.shape[:1]:
        raise ValueError(f"the {what} needs t (T,) and positions (T, N, 3), got {t.shape} and {pos.shape}")
    finite = np.flatnonzero(np.all(np.isfinite(pos), axis=(1, 2)) & np.isfinite(t))
    if finite.size == 0:
        raise ValueError(f"no finite sample to draw in the {what}: all {len(t)} samples of the rollout have "
                         "a NaN or infinite position (the episode diverged at its start, or nothing was logged)")
    return int(finite[-1]) + 1


def write_video(path: str, scenario: Scenario, t: np.ndarray, pos: np.ndarray, rot: np.ndarray | None = None,
                target: np.ndarray | None = None, *, fps: int = VIDEO_FPS,
                progress: Callable[[float, float], None] | None = None) -> tuple[str, int]:
    """Write an MP4 (H.264, imageio's ffmpeg plugin) of a logged rollout in real time at ``fps``.

    ``t`` ``(T,)`` s, ``pos`` ``(T, N, 3)``, optional ``rot`` ``(T, N, 3, 3)`` and ``target``
    ``(T, 3)`` (default: the scenario's target). Samples after the last finite one (an episode
    that ended early) are left out. The camera follows the swarm (:func:`video_limits`): centred
    on its centroid, fitted to the formation over :data:`FOLLOW_WINDOW_S` s around each frame; a
    target off view is drawn hollow at the view's edge, towards it, with its distance in the
    caption. ``progress(t, t_end)`` is called after each frame with its simulated time (a
    :class:`~quadformation_env.harness.progress.SimTimeBar`). Returns the path and the number of frames.
    The file's folder is created where it does not exist.

    Raises:
        ValueError: No sample has every position finite (nothing to draw).
    """
    t, pos = np.asarray(t, dtype=np.float64), np.asarray(pos, dtype=np.float64)
    end = finite_end(t, pos, "video")
    try:
        import imageio.v2 as imageio
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise DependencyNotInstalled('videos need imageio: pip install "quadformation_env[viz]"') from exc
    idx = frame_indices(t[:end], fps)
    target = scenario.target.position(t) if target is None else np.asarray(target, dtype=np.float64)
    limits = video_limits(scenario, t[:end], pos[:end], idx)
    renderer = SwarmRenderer(scenario, follow=True)
    folder = os.path.dirname(os.path.abspath(os.fspath(path)))
    os.makedirs(folder, exist_ok=True)
    try:
        with imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", quality=7,
                                macro_block_size=16, ffmpeg_log_level="error") as writer:
            for k, i in enumerate(idx):
                renderer.set_limits(limits[k])
                renderer.record_state(t[i], pos[i], target[i])
                writer.append_data(renderer.draw_state(t[i], pos[i], None if rot is None else rot[i], target[i]))
                if progress is not None:
                    progress(t[i], t[idx[-1]])
    finally:
        renderer.close()
    return str(path), len(idx)
