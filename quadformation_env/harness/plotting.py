"""Figures of an expert rollout (the paper's Figures 5-10) and of a Monte Carlo study.

matplotlib (the ``viz`` extra) is imported lazily inside the functions; figures are built with
the object-oriented API on an Agg canvas, so nothing touches pyplot's global state or needs a
display.

>>> from quadformation_env.harness.evaluation import run_expert
>>> from quadformation_env.harness.plotting import plot_expert_run
>>> paths = plot_expert_run(run_expert("paper", duration=5.0), "outputs/paper")  # doctest: +SKIP
"""

from __future__ import annotations

import os

import numpy as np
from gymnasium.error import DependencyNotInstalled

from .metrics import SETTLE_TOL

__all__ = [
    "FIGURE_FILES",
    "fig5_trajectories",
    "fig6_distance_errors",
    "fig7_attitude_errors",
    "fig8_rate_errors",
    "fig9_thrust",
    "fig10_torques",
    "fig_monte_carlo",
    "plot_expert_run",
    "plot_monte_carlo",
]

FIGURE_FILES = {
    "fig5": "fig5_trajectories.png",
    "fig6": "fig6_distance_errors.png",
    "fig7": "fig7_attitude_errors.png",
    "fig8": "fig8_rate_errors.png",
    "fig9": "fig9_thrust.png",
    "fig10": "fig10_torques.png",
}
"""File names written by :func:`plot_expert_run`."""

ZOOM_T = 10.0
"""Start (s) of the zoomed steady-state panels; shortened for runs shorter than 20 s."""


def _mpl():
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise DependencyNotInstalled('plotting needs matplotlib: pip install "quadformation_env[viz]"') from exc
    return Figure, FigureCanvasAgg


def _figure(figsize):
    fig_cls, canvas_cls = _mpl()
    fig = fig_cls(figsize=figsize, layout="constrained")
    canvas_cls(fig)
    return fig


def _colors(n):
    base = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
            "tab:cyan", "tab:gray"]
    return [base[i % len(base)] for i in range(n)]


_LINESTYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1)), (0, (3, 1)))


def _linestyles(n):
    """A line style per vehicle, so that vehicles drawn in one panel stay apart where they coincide."""
    return [_LINESTYLES[i % len(_LINESTYLES)] for i in range(n)]


def _zoom_start(t: np.ndarray) -> float:
    t_end = float(t[-1]) if len(t) else 0.0
    step = float(t[1] - t[0]) if len(t) > 1 else 0.0  # a run of 20 s logs its last sample at 20 s - dt
    return ZOOM_T if t_end + step >= 2 * ZOOM_T - 1e-9 else 0.5 * t_end


def _vehicle_label(run, i: int) -> str:
    return f"vehicle {i + 1}" + (" (leader)" if i == run.leader else "")


SMOOTH_S = 0.5
"""Window (s) of the mean and min-max band drawn for the noisy steady-state samples."""
ACQ_WINDOW_S = 0.05
"""Window (s) of the mean and min-max band in the acquisition panels (1 s to 10 s) of Figs. 7, 8, 10."""
FIRST_S = 1.0
"""End (s) of the initial-transient panels of Figs. 7, 8 and 10."""
ZOOM_LINEAR_M = 0.1
"""Fig. 6's zoom is linear within this distance error (m) and logarithmic beyond."""


def _window_stats(t: np.ndarray, y: np.ndarray, window: float = SMOOTH_S):
    """Centre time, mean, min and max of ``y`` over consecutive windows of ``window`` seconds."""
    if len(t) < 2:
        return t, y, y, y
    k = np.floor((t - t[0]) / window).astype(np.int64)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(k)) + 1])
    count = np.diff(np.concatenate([starts, [len(t)]]))
    return (np.add.reduceat(t, starts) / count, np.add.reduceat(y, starts) / count,
            np.minimum.reduceat(y, starts), np.maximum.reduceat(y, starts))


def _band(ax, t, y, colour, mask=None, window: float = SMOOTH_S, alpha: float = 0.25, ls="-"):
    """Mean line and min-max band of ``y[mask]`` over windows of ``window`` seconds."""
    m = slice(None) if mask is None else mask
    c, mean, lo, hi = _window_stats(t[m], y[m], window)
    ax.fill_between(c, lo, hi, color=colour, alpha=alpha, lw=0)
    ax.plot(c, mean, color=colour, lw=1.3, ls=ls)


def _band_handles(windows: str = f"{SMOOTH_S:g} s", colour="0.35"):
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    return [Line2D([], [], color=colour, lw=1.2, label=f"mean over windows of {windows}"),
            Patch(color=colour, alpha=0.25, lw=0, label=f"min-max over windows of {windows}")]


def _windows(t: np.ndarray) -> tuple[float, float]:
    """Ends of the initial-transient window (1 s) and of the acquisition window (:func:`_zoom_start`)."""
    tz = _zoom_start(t)
    return min(FIRST_S, 0.5 * tz), tz


def _save(fig, path, dpi):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return os.fspath(path)


# ---------------------------------------------------------------------------------------------
# Figures 5-10
# ---------------------------------------------------------------------------------------------
FINAL_S = 5.0
"""Length (s) of the path drawn in Fig. 5's zoom on the final formation."""


def fig5_trajectories(run):
    """3D trajectories (equal scale on the three axes, at most 5 ticks per axis), their top view,
    and a zoom on the final formation (top view of the last :data:`FINAL_S` s, where the end
    markers of the whole-run views would overlap): vehicles, target path, start and end markers,
    the final formation; every line and marker in one legend under the panels."""
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    fig = _figure((16.5, 6.8))
    # an empty column after the 3D axes: its z label lies outside the axes' box, where the layout does not see it
    gs = fig.add_gridspec(1, 4, width_ratios=[1.3, 0.1, 1.0, 0.85])
    ax = fig.add_subplot(gs[0], projection="3d", computed_zorder=False)
    top = fig.add_subplot(gs[2])
    zoom = fig.add_subplot(gs[3])
    cols = _colors(run.n)
    tp = run.target_pos
    t_end = float(run.t[-1])
    pts = np.concatenate([run.pos.reshape(-1, 3), tp])
    lo, hi = np.nanmin(pts, 0), np.nanmax(pts, 0)
    pad = 0.04 * float((hi - lo).max()) + 0.1
    lo, hi = lo - pad, hi + pad
    last = run.t >= t_end - FINAL_S - 1e-9
    for axis, view, rows, ms in ((ax, slice(0, 3), slice(None), 6), (top, slice(0, 2), slice(None), 6),
                                 (zoom, slice(0, 2), last, 8)):
        for i in range(run.n):
            p = run.pos[rows, i, view].T
            axis.plot(*p, color=cols[i], lw=1.4, zorder=2)
            if axis is not zoom:
                axis.plot(*p[:, :1], ls="none", marker="o", ms=ms, color=cols[i], mec="k", mew=0.6, zorder=4)
            axis.plot(*p[:, -1:], ls="none", marker="s", ms=ms, color=cols[i], mec="k", mew=0.6, zorder=4)
        axis.plot(*tp[rows, view].T, color="k", ls="--", lw=1.2, zorder=3)
        if axis is not zoom:
            axis.plot(*tp[:1, view].T, ls="none", marker="o", ms=6, color="k", zorder=5)
        for i, j in run.edges:
            axis.plot(*run.pos[-1, [i, j]][:, view].T, color="0.35", lw=1.0, zorder=5)
        # the target's end marker is hollow and drawn last, so the leader's end marker shows through it
        axis.plot(*tp[-1:, view].T, ls="none", marker="*", ms=2.2 * ms, mfc="none", mec="k", mew=1.3, zorder=6)
    for setter, a, b in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), lo, hi, strict=True):
        setter(a, b)
    ax.set_box_aspect(hi - lo)  # equal scale: 1 m is as long on every axis
    ax.set_proj_type("ortho")  # and no perspective foreshortening
    for a in (ax.xaxis, ax.yaxis, ax.zaxis):
        a.set_major_locator(MaxNLocator(nbins=4, steps=[1, 2, 2.5, 5, 10]))  # tick labels that do not touch
    ax.tick_params(labelsize=8, pad=1)
    ax.set_xlabel("x (east) [m]", labelpad=4)
    ax.set_ylabel("y (north) [m]", labelpad=4)
    ax.set_zlabel("z (up) [m]", labelpad=2)
    ax.set_title(f"Fig. 5 - trajectories ({run.scenario}, {t_end:.0f} s), equal scale")
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x (east) [m]")
    top.set_ylabel("y (north) [m]")
    top.set_title("top view (x-y)")
    top.grid(alpha=0.3)
    fin = np.concatenate([run.pos[-1, :, :2], tp[-1:, :2]])
    centre = 0.5 * (fin.min(0) + fin.max(0))
    half = 0.5 * float((fin.max(0) - fin.min(0)).max()) + 0.35 * float(max(run.edge_d, default=1.0))
    zoom.set_xlim(centre[0] - half, centre[0] + half)
    zoom.set_ylim(centre[1] - half, centre[1] + half)
    zoom.set_aspect("equal", adjustable="box")
    zoom.set_xlabel("x (east) [m]")
    zoom.set_ylabel("y (north) [m]")
    zoom.set_title(f"zoom: the formation at t = {t_end:.0f} s\n(top view, paths of the last {FINAL_S:g} s)")
    zoom.grid(alpha=0.3)
    handles = [Line2D([], [], color=cols[i], lw=1.4, label=_vehicle_label(run, i)) for i in range(run.n)]
    handles += [
        Line2D([], [], color="k", ls="--", lw=1.2, label="target path"),
        Line2D([], [], ls="none", marker="o", ms=7, color="0.7", mec="k", mew=0.6, label="vehicle at t = 0"),
        Line2D([], [], ls="none", marker="s", ms=7, color="0.7", mec="k", mew=0.6,
               label=f"vehicle at t = {t_end:.0f} s"),
        Line2D([], [], ls="none", marker="o", ms=6, color="k", label="target at t = 0"),
        Line2D([], [], ls="none", marker="*", ms=14, mfc="none", mec="k", mew=1.3,
               label=f"target at t = {t_end:.0f} s"),
        Line2D([], [], color="0.35", lw=1.0, label=f"formation edges at t = {t_end:.0f} s"),
    ]
    fig.legend(handles=handles, fontsize=9, loc="outside lower center", ncols=min(len(handles), 5))
    return fig


def fig6_distance_errors(run):
    """Distance errors e_ij with both funnel walls as distance errors: the whole run, and a zoom
    on a symmetric-log axis (linear near 0) that keeps both walls and the +-0.05 m band in view."""
    fig = _figure((10.0, 8.0))
    ax_full, ax_zoom = fig.subplots(2, 1)
    t = run.t
    cols = _colors(len(run.edges))
    lo_w, up_w = run.funnel_error_walls()
    tz = _zoom_start(t)
    several = len({round(float(x), 9) for x in run.edge_d}) > 1
    for ax in (ax_full, ax_zoom):
        done = set()
        for e in range(len(run.edges)):
            key = round(float(run.edge_d[e]), 9)
            if key in done:
                continue
            done.add(key)
            suffix = f" (d = {run.edge_d[e]:g} m)" if several else ""
            ax.plot(t, up_w[:, e], color="k", ls="--", lw=1.1,
                    label="upper funnel wall \u221a(d\u00b2+U(t)) - d" + suffix)
            ax.plot(t, lo_w[:, e], color="k", ls="-.", lw=1.1,
                    label="lower funnel wall \u221a(d\u00b2+L(t)) - d" + suffix)
        for e, name in enumerate(run.edge_names):
            ax.plot(t, run.edge_error[:, e], color=cols[e], lw=1.3, label=name)
        ax.axhline(0.0, color="0.6", lw=0.6)
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    for sgn in (-1.0, 1.0):
        ax_zoom.axhline(sgn * SETTLE_TOL, color="tab:gray", ls=":", lw=1.2,
                        label=f"\u00b1{SETTLE_TOL:g} m (settle band)" if sgn > 0 else None)
    ax_full.set_ylabel("e_ij = |p_i - p_j| - d_ij [m]")
    ax_full.set_title("Fig. 6 - distance errors and the prescribed-performance funnel")
    ax_full.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax_zoom.set_xlim(tz, t[-1])
    m = t >= tz
    if m.any():
        low = float(np.nanmin(lo_w[m])) if lo_w.size else -SETTLE_TOL
        high = float(np.nanmax(up_w[m])) if up_w.size else SETTLE_TOL
        ax_zoom.set_ylim(min(low, -2 * SETTLE_TOL) * 1.25, max(high, 2 * SETTLE_TOL) * 1.6)
    ax_zoom.set_yscale("symlog", linthresh=ZOOM_LINEAR_M, linscale=2.5)
    lo_y, hi_y = ax_zoom.get_ylim()
    ticks = [v for v in (-10.0, -1.0, -0.1, -SETTLE_TOL, 0.0, SETTLE_TOL, 0.1, 1.0, 10.0) if lo_y <= v <= hi_y]
    ax_zoom.set_yticks(ticks, [f"{v:g}" for v in ticks])
    ax_zoom.set_ylabel(f"e_ij [m] (linear within \u00b1{ZOOM_LINEAR_M:g} m, log beyond)")
    ax_zoom.set_title(f"zoom: t \u2265 {tz:g} s, both funnel walls and the settle band")
    ax_zoom.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


def _peak(t, ys, mask):
    """``(value, vehicle, time)`` of the largest ``|y|`` of any vehicle over ``mask``."""
    best = (0.0, 0, float(t[0]) if len(t) else 0.0)
    for i, y in enumerate(ys):
        v = np.where(mask & np.isfinite(y), np.abs(y), -np.inf)
        k = int(np.argmax(v))
        if np.isfinite(v[k]) and v[k] > abs(best[0]):
            best = (float(y[k]), i, float(t[k]))
    return best


def _per_axis_figure(run, data, title, quantity, unit, scale=1.0):
    """3 rows (components) x 3 columns, every vehicle a line of its own colour and style in every
    panel: the initial transient (t <= 1 s, every sample; its peak marked and printed in the
    title), the acquisition (1 s to 10 s, mean and min-max band over 0.05 s windows) and the
    steady state (t >= 10 s, mean and min-max band over 0.5 s windows). The columns share their
    time axis; one legend under the panels."""
    from matplotlib.lines import Line2D

    n = run.n
    fig = _figure((13.0, 10.5))
    gs = fig.add_gridspec(3, 3)
    t = run.t
    t1, tz = _windows(t)
    cols, styles = _colors(n), _linestyles(n)
    first, acq, steady = t <= t1 + 1e-9, (t >= t1 - 1e-9) & (t <= tz + 1e-9), t >= tz - 1e-9
    column_axes: list = [None, None, None]
    for c in range(3):
        ys = [data[:, i, c] * scale for i in range(n)]
        label = f"{quantity[c]} [{unit}]"
        axes = []
        for k in range(3):
            ax = fig.add_subplot(gs[c, k], sharex=column_axes[k])
            column_axes[k] = column_axes[k] or ax
            axes.append(ax)
        ax_a, ax_b, ax_c = axes
        for i in range(n):
            ax_a.plot(t[first], ys[i][first], color=cols[i], ls=styles[i], lw=1.3)
            _band(ax_b, t, ys[i], cols[i], acq, window=ACQ_WINDOW_S, alpha=0.15, ls=styles[i])
            _band(ax_c, t, ys[i], cols[i], steady, alpha=0.15, ls=styles[i])
        peak, who, when = _peak(t, ys, first)
        ax_a.plot([when], [peak], ls="none", marker="o", ms=9, mfc="none", mec="k", mew=1.2, zorder=5)
        ax_a.set_title(f"{quantity[c]}, t \u2264 {t1:g} s: peak {peak:.3g} {unit}\n"
                       f"({_vehicle_label(run, who)}, t = {when:.3g} s)", fontsize=10)
        ax_b.set_title(f"{quantity[c]}, {t1:g} s \u2264 t \u2264 {tz:g} s", fontsize=10)
        ax_c.set_title(f"{quantity[c]}, t \u2265 {tz:g} s (steady state)", fontsize=10)
        # a margin before t = 0: the first samples (the peak, for the torques) stand clear of the axis line
        ax_a.set_xlim(-0.04 * t1, t1)
        ax_b.set_xlim(t1, tz)
        ax_c.set_xlim(tz, t[-1])
        for ax in axes:
            ax.margins(y=0.08)
            ax.axhline(0.0, color="0.6", lw=0.6, zorder=0)
            ax.grid(alpha=0.3)
            ax.set_xlabel("t [s]", fontsize=10)
            ax.set_ylabel(label, fontsize=10)
            ax.tick_params(labelsize=9)
    handles = [Line2D([], [], color=cols[i], ls=styles[i], lw=1.5, label=_vehicle_label(run, i)) for i in range(n)]
    handles.append(Line2D([], [], ls="none", marker="o", ms=9, mfc="none", mec="k", mew=1.2,
                          label="peak of the initial transient"))
    windows = f"{ACQ_WINDOW_S:g} s up to {tz:g} s, {SMOOTH_S:g} s after"
    fig.legend(handles=handles + _band_handles(windows), loc="outside lower center", ncols=min(n + 3, 4),
               fontsize=10)
    fig.suptitle(title, fontsize=13)
    return fig


def fig7_attitude_errors(run):
    """Attitude tracking errors (phi - phi_d, theta - theta_d, wrap(psi - psi_d)), degrees."""
    return _per_axis_figure(
        run, run.attitude_error, "Fig. 7 - attitude tracking errors (true ZYX angles minus the expert's desired)",
        ["\u03c6 - \u03c6_d", "\u03b8 - \u03b8_d", "\u03c8 - \u03c8_d"], "deg", scale=np.degrees(1.0))


def fig8_rate_errors(run):
    """Angular-velocity errors Omega - alpha (body axes), rad/s."""
    return _per_axis_figure(
        run, run.omega_error, "Fig. 8 - angular-velocity errors \u03a9 - \u03b1 (body axes)",
        ["\u03a9_x - \u03b1_x", "\u03a9_y - \u03b1_y", "\u03a9_z - \u03b1_z"], "rad/s")


def fig9_thrust(run, f_max: float | None = None):
    """Commanded collective thrust: every vehicle over the acquisition (t <= 10 s, mean and min-max
    band over 0.05 s windows) with f_max, hover and the lowest commanded thrust marked, then the
    steady state one panel per vehicle (mean and min-max band over 0.5 s windows); one legend
    under the panels, so that it covers no curve."""
    from matplotlib.lines import Line2D

    n = run.n
    fig = _figure((max(10.0, 3.2 * n + 0.6), 8.2))
    gs = fig.add_gridspec(2, n)
    ax_top = fig.add_subplot(gs[0, :])
    t = run.t
    tz = _zoom_start(t)
    cols, styles = _colors(n), _linestyles(n)
    f_lines = sorted(set(np.atleast_1d(run.extra.get("f_max", [] if f_max is None else [f_max])).tolist()))
    hover_lines = sorted(set(np.atleast_1d(run.extra.get("hover_thrust", [])).tolist()))
    early = t <= tz + 1e-9
    handles = []
    for i in range(n):
        _band(ax_top, t, run.thrust[:, i], cols[i], early, window=ACQ_WINDOW_S, alpha=0.15, ls=styles[i])
        handles.append(Line2D([], [], color=cols[i], ls=styles[i], lw=1.3, label=_vehicle_label(run, i)))
    for fm in f_lines:
        ax_top.axhline(fm, color="k", ls="--", lw=1.0)
    if f_lines:
        handles.append(Line2D([], [], color="k", ls="--", lw=1.0, label="f_max"))
    if early.any():
        k, i = np.unravel_index(int(np.nanargmin(np.where(early[:, None], run.thrust, np.inf))), run.thrust.shape)
        f_min = float(run.thrust[k, i])
        ax_top.plot([t[k]], [f_min], ls="none", marker="v", ms=9, color=cols[i], mec="k", mew=0.8, zorder=5)
        handles.append(Line2D([], [], ls="none", marker="v", ms=9, color="0.7", mec="k", mew=0.8,
                              label=f"lowest thrust, t \u2264 {tz:g} s: {f_min:.3g} N "
                                    f"({_vehicle_label(run, i)}, t = {t[k]:.3g} s)"))
    share = None
    steady = []
    for i in range(n):
        ax = fig.add_subplot(gs[1, i], sharey=share)
        share = share or ax
        _band(ax, t, run.thrust[:, i], cols[i], t >= tz, ls=styles[i])
        ax.set_xlim(tz, t[-1])
        ax.set_title(f"{_vehicle_label(run, i)}, t \u2265 {tz:g} s", fontsize=10)
        steady.append(ax)
    for ax in (ax_top, *steady):
        for hv in hover_lines:
            ax.axhline(hv, color="0.4", ls=":", lw=1.0)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("thrust f [N]")
        ax.grid(alpha=0.3)
    if hover_lines:
        handles.append(Line2D([], [], color="0.4", ls=":", lw=1.0, label="hover thrust m g"))
    ax_top.set_xlim(0.0, tz)
    ax_top.set_title(f"Fig. 9 - collective thrust, acquisition t \u2264 {tz:g} s")
    windows = f"{ACQ_WINDOW_S:g} s up to {tz:g} s, {SMOOTH_S:g} s after"
    ax_top.set_ylim(bottom=0.0)  # thrust is non-negative
    fig.legend(handles=handles + _band_handles(windows), fontsize=9, ncols=2, loc="outside lower center")
    return fig


def fig10_torques(run):
    """Commanded body torques per vehicle and axis, N m."""
    return _per_axis_figure(run, run.torque, "Fig. 10 - body torques",
                            ["\u03c4_x", "\u03c4_y", "\u03c4_z"], "N m")


def plot_expert_run(run, out_dir, *, dpi: int = 120, progress=None) -> list[str]:
    """Write the six figures of ``run`` (an :class:`~quadformation_env.harness.evaluation.ExpertRun`) as
    PNGs into ``out_dir`` (file names in :data:`FIGURE_FILES`); returns the paths.
    ``progress(path)`` is called after each figure."""
    makers = {
        "fig5": fig5_trajectories,
        "fig6": fig6_distance_errors,
        "fig7": fig7_attitude_errors,
        "fig8": fig8_rate_errors,
        "fig9": fig9_thrust,
        "fig10": fig10_torques,
    }
    paths = []
    for key, make in makers.items():
        fig = make(run)
        paths.append(_save(fig, os.path.join(os.fspath(out_dir), FIGURE_FILES[key]), dpi))
        if progress is not None:
            progress(paths[-1])
    return paths


# ---------------------------------------------------------------------------------------------
# Monte Carlo
# ---------------------------------------------------------------------------------------------
def plot_monte_carlo(result, path, *, dpi: int = 120) -> str:
    """Write :func:`fig_monte_carlo` of ``result`` as a PNG; returns the path."""
    return _save(fig_monte_carlo(result), os.fspath(path), dpi)


def fig_monte_carlo(result):
    """Histograms of settle time, min inter-agent distance, min b3_z and the interception error
    over the last 10 s, from a :class:`~quadformation_env.harness.evaluation.MonteCarloResult`."""
    from matplotlib.patches import Patch

    fig = _figure((10.0, 7.5))
    axes = fig.subplots(2, 2)
    s = result.summary()
    settle = result.settle_time[np.isfinite(result.settle_time)]
    n_never = int(np.sum(~np.isfinite(result.settle_time)))
    d_c = result.settings.get("collision_distance_m")
    icpt = np.asarray(result.interception_error_last10s, dtype=np.float64)
    panels = [
        (axes[0, 0], settle, "settle time (all |e_ij| < 0.05 m for good) [s]",
         f"settle time: {len(settle)} settled, {n_never} not settled at the end", None),
        (axes[0, 1], result.min_distance, "min inter-vehicle distance over the run, all pairs [m]",
         f"closest approach: min {np.nanmin(result.min_distance):.3f} m",
         (d_c, None if d_c is None else f"collision distance d_c = {d_c:g} m")),
        (axes[1, 0], result.min_b3z, "min cos\u03c6 cos\u03b8 (b3_z) over the run [-]",
         f"largest tilt: min cos\u03c6 cos\u03b8 = {np.nanmin(result.min_b3z):.3f}",
         (0.0, "overturn boundary (cos\u03c6 cos\u03b8 = 0)")),
        (axes[1, 1], icpt, "leader interception error, mean over the last 10 s [m]",
         "interception: mean " + (f"{np.nanmean(icpt):.3f} m" if np.isfinite(icpt).any() else "n/a"), None),
    ]
    ok = np.asarray(result.success, dtype=bool)
    colours = ["tab:blue", "tab:red"]
    for ax, data, xlabel, note, line in panels:
        data = np.asarray(data, dtype=np.float64)
        fin = np.isfinite(data)
        if fin.any():
            bins = np.histogram_bin_edges(data[fin], bins=min(40, max(5, int(fin.sum()) // 4)))
            ax.hist([data[fin & ok], data[fin & ~ok]], bins=bins, stacked=True, color=colours, alpha=0.85,
                    edgecolor="white")
        else:
            ax.text(0.5, 0.5, "no finite values", ha="center", va="center", transform=ax.transAxes)
        if line is not None and line[0] is not None:
            ax.axvline(line[0], color="k", ls="--", lw=1.2, label=line[1])
            ax.legend(fontsize=8, loc="upper left")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
        ax.set_title(note, fontsize=9)
    failure = "not a success (a violation, an early end, or some |e_ij| \u2265 0.05 m at the end)"
    fig.legend(handles=[Patch(color=colours[0], alpha=0.85, label="success"),
                        Patch(color=colours[1], alpha=0.85, label=failure)],
               loc="outside lower center", ncol=2, fontsize=9)
    viol = ", ".join(f"{k} {v}" for k, v in s["runs_violating"].items())
    st = result.settings
    fig.suptitle(
        f"Monte Carlo: {result.runs} runs of '{result.scenario}', {st.get('duration_s', 0):g} s, jitter "
        f"\u00b1{st.get('position_jitter_m', 0):g} m, tilt \u2264 {st.get('max_tilt_deg', 0):g}\u00b0 - success "
        f"{100 * (s['success_rate'] or 0):.1f} %\nruns violating: {viol}; initial draws rejected (outside the "
        f"funnel): {s['initial_draws_rejected']}"
    )
    return fig
