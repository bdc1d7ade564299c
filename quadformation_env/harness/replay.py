"""Interactive 3D replay of a rollout: one self-contained HTML file that opens in a browser.

It shows every vehicle's trajectory, the formation's edges coloured by their funnel margin
(:func:`quadformation_env.envs.render.funnel_margin`, the distance of the edge's length to the
nearer funnel wall: red on a wall, green from the funnel's final half-width on),
the vehicles and the target at the replayed instant, the target's path, and a time slider
with play and pause buttons (frames at :data:`REPLAY_RATE` Hz, and a last one at the log's last
sample, so the slider reaches the end of the run; the scene keeps equal scale on its three
axes, and the camera starts far enough out that the axes and their titles fit; drag to
rotate, scroll to zoom).

Why plotly: it writes one self-contained HTML file (plotly.js is embedded with
``include_plotlyjs=True``, about 5 MB), so the replay needs no server, no network and no
Python to view; it can be mailed or attached to a report and opens offline in any browser.
It is an optional integration at the edge of the package: only the scripts that write a
replay import this module (``pip install "quadformation_env[viz]"``).

>>> from quadformation_env import make_scenario
>>> from quadformation_env.harness.evaluation import run_expert
>>> from quadformation_env.harness.replay import write_replay
>>> run = run_expert("paper", duration=20.0)                                   # doctest: +SKIP
>>> write_replay("paper.html", make_scenario("paper"), run.t, run.pos, run.target_pos)  # doctest: +SKIP
"""

from __future__ import annotations

import os

import numpy as np
from gymnasium.error import DependencyNotInstalled

from ..envs.render import final_half_width, finite_end, frame_indices, funnel_margin
from ..scenarios import Scenario

__all__ = ["REPLAY_RATE", "write_replay"]

REPLAY_RATE = 10.0
"""Frames per simulated second of a replay (600 frames for a 60 s episode)."""
REPLAY_EYE = dict(x=1.55, y=1.55, z=1.0)
"""The replay camera's start position (plotly scene units): the whole box and its axis titles in view."""
PATH_RATE = 25.0
"""Samples per simulated second of the drawn trajectories."""
_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf",
            "#7f7f7f")
_MARGIN_SCALE = [[0.0, "#d62728"], [0.2, "#ff7f0e"], [0.5, "#bcbd22"], [1.0, "#2ca02c"]]


def _plotly():
    try:
        import plotly.graph_objects as go
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise DependencyNotInstalled('the replay needs plotly: pip install "quadformation_env[viz]"') from exc
    return go


def _vehicle_name(sc: Scenario, i: int) -> str:
    return f"vehicle {i + 1}" + (" (leader)" if i == sc.leader else "")


def write_replay(path: str | os.PathLike, scenario: Scenario, t: np.ndarray, pos: np.ndarray,
                 target: np.ndarray | None = None, *, rate: float = REPLAY_RATE, title: str | None = None) -> str:
    """Write the replay of a logged rollout as a self-contained HTML file; returns its path.

    Args:
        path: Output ``.html`` file.
        scenario: The rollout's scenario (graph, funnel, leader; the target when ``target`` is None).
        t: Sample times ``(T,)``, s. pos: Vehicle positions ``(T, N, 3)``, m (samples after the
            last finite one, from an episode that ended early, are left out).
        target: Target positions ``(T, 3)``, m (default: the scenario's target at ``t``).
        rate: Frames per simulated second. title: Figure title (default: the scenario's name).

    Raises:
        ValueError: No sample has every position finite (nothing to draw). The file's folder is
            created where it does not exist.
    """
    sc = scenario
    t, pos = np.asarray(t, dtype=np.float64), np.asarray(pos, dtype=np.float64)
    end = finite_end(t, pos, "replay")
    go = _plotly()
    t, pos = t[:end], pos[:end]
    tgt = sc.target.position(t) if target is None else np.asarray(target, dtype=np.float64)[:end]
    frames_at = frame_indices(t, rate, include_last=True)  # the slider ends at the last sample
    path_at = frame_indices(t, PATH_RATE)
    edges = np.asarray(sc.graph.edges, dtype=np.int64).reshape(-1, 2)
    full = final_half_width(sc)  # the colour scale: 0 m (on a wall) to the final half-width (green)
    margin = np.clip(funnel_margin(sc, t[frames_at], pos[frames_at]), 0.0, full)
    leader = sc.leader
    cols = [_COLOURS[i % len(_COLOURS)] for i in range(sc.n)]

    def r3(a):  # mm, float32: a quarter of the file size of float64 at full precision
        return np.round(np.asarray(a, dtype=np.float64), 3).astype(np.float32)

    def xyz(points: np.ndarray) -> dict:
        return dict(x=r3(points[..., 0]), y=r3(points[..., 1]), z=r3(points[..., 2]))

    def edge_points(f: int) -> np.ndarray:
        p = pos[frames_at[f]]
        seg = np.full((3 * len(edges), 3), np.nan)  # NaN rows break the line between edges
        seg[0::3], seg[1::3] = p[edges[:, 0]], p[edges[:, 1]]
        return seg

    def moving(f: int, style: bool) -> list:
        """The edges, vehicles and target at frame ``f``; ``style``: with their styling (the first
        frame), else only what changes (each animation frame updates those attributes)."""
        colour = np.repeat(margin[f], 3).astype(np.float32)
        edge_line = dict(color=colour)
        kw: list[dict] = [{}, {}, {}]
        if style:
            edge_line.update(colorscale=_MARGIN_SCALE, cmin=0.0, cmax=full, width=7, showscale=True,
                             colorbar=dict(len=0.5, x=0.92, y=0.45, title=dict(
                                 text="edge length's distance<br>to the nearer<br>funnel wall [m]")))
            kw = [dict(mode="lines", name="edges", hoverinfo="skip", showlegend=False),
                  dict(mode="markers", name="vehicles (leader: diamond)",
                       marker=dict(size=[8 if i == leader else 5 for i in range(sc.n)], color=cols,
                                   symbol=["diamond" if i == leader else "circle" for i in range(sc.n)],
                                   line=dict(color="black", width=1)),
                       text=[_vehicle_name(sc, i) for i in range(sc.n)], hovertemplate="%{text}<extra></extra>"),
                  dict(mode="markers", name="target", marker=dict(size=6, color="black", symbol="square"),
                       hovertemplate="target<extra></extra>")]
        return [go.Scatter3d(**xyz(edge_points(f)), line=edge_line, **kw[0]),
                go.Scatter3d(**xyz(pos[frames_at[f]]), **kw[1]),
                go.Scatter3d(**xyz(tgt[frames_at[f]][None]), **kw[2])]

    static = [go.Scatter3d(**xyz(pos[path_at, i]), mode="lines", line=dict(color=cols[i], width=2), opacity=0.55,
                           name=f"{_vehicle_name(sc, i)} trajectory", hoverinfo="skip")
              for i in range(sc.n)]
    static.append(go.Scatter3d(**xyz(tgt[path_at]), mode="lines",
                               line=dict(color="black", width=2, dash="dash"), name="target path", hoverinfo="skip"))
    static.append(go.Scatter3d(x=[None], y=[None], z=[None], mode="lines", hoverinfo="skip",  # the edges' legend entry
                               line=dict(color=_MARGIN_SCALE[-1][1], width=7),
                               name="formation edges (colour: funnel margin)"))
    updated = list(range(len(static), len(static) + 3))
    frames = [go.Frame(data=moving(f, style=False), traces=updated, name=f"{t[i]:.1f}")
              for f, i in enumerate(frames_at)]
    fig = go.Figure(data=[*static, *moving(0, style=True)], frames=frames)
    play = dict(frame=dict(duration=1000.0 / rate, redraw=True), fromcurrent=True, mode="immediate",
                transition=dict(duration=0))
    steps = [dict(method="animate", label=fr.name, args=[[fr.name], {**play, "frame": dict(duration=0, redraw=True)}])
             for fr in frames]
    fig.update_layout(
        title=dict(text=title or f"{sc.name}: {sc.n} vehicles, {t[-1] if len(t) else 0.0:.0f} s", x=0.02),
        scene=dict(aspectmode="data", xaxis_title="x (east) [m]", yaxis_title="y (north) [m]",
                   zaxis_title="z (up) [m]", domain=dict(x=[0.0, 0.9], y=[0.12, 1.0]),
                   camera=dict(eye=REPLAY_EYE)),  # plotly's default (1.25, 1.25, 1.25) cuts the axis titles
        legend=dict(x=0.0, y=1.0, bgcolor="rgba(255,255,255,0.8)"),
        margin=dict(l=0, r=0, t=40, b=0),
        updatemenus=[dict(type="buttons", direction="left", x=0.02, y=0.02, xanchor="left", yanchor="bottom",
                          buttons=[dict(label="play", method="animate", args=[None, play]),
                                   dict(label="pause", method="animate",
                                        args=[[None], dict(frame=dict(duration=0, redraw=False), mode="immediate")])])],
        sliders=[dict(active=0, steps=steps, x=0.15, len=0.8, y=0.02, yanchor="bottom",
                      currentvalue=dict(prefix="t = ", suffix=" s"), pad=dict(t=0, b=0))],
    )
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.write_html(path, include_plotlyjs=True, full_html=True, auto_play=False)
    return path
