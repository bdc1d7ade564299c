"""Figures of an expert rollout (the paper's Figures 5-10) and of a Monte Carlo study.

matplotlib (the ``viz`` extra) is imported lazily inside the functions; figures are built with
the object-oriented API on an Agg canvas, so nothing touches pyplot's global state or needs a
display.

>>> from quadformation_env.evaluation import run_expert
>>> from quadformation_env.plotting import plot_expert_run
>>> paths = plot_expert_run(run_expert("paper", duration=5.0), "outputs/paper")  # doctest: +SKIP
"""

from __future__ import annotations

import os

import numpy as np
from gymnasium.error import DependencyNotInstalled

__all__ = [
    "FIGURE_FILES",
    "fig5_trajectories",
    "fig6_distance_errors",
    "fig7_attitude_errors",
    "fig8_rate_errors",
    "fig9_thrust",
    "fig10_torques",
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


def _zoom_start(t: np.ndarray) -> float:
    t_end = float(t[-1]) if len(t) else 0.0
    return ZOOM_T if t_end >= 2 * ZOOM_T else 0.5 * t_end


def _vehicle_label(run, i: int) -> str:
    return f"vehicle {i + 1}" + (" (leader)" if i == run.leader else "")


def _autoscale_y(ax, t, series, t0, pad=0.1):
    """Y-limits of ``ax`` from the samples with ``t >= t0`` of every array in ``series``."""
    m = t >= t0
    vals = [np.asarray(s)[m] for s in series if np.any(m)]
    vals = [v[np.isfinite(v)] for v in vals]
    vals = [v for v in vals if v.size]
    if not vals:
        return
    lo = min(float(v.min()) for v in vals)
    hi = max(float(v.max()) for v in vals)
    span = hi - lo if hi > lo else max(abs(hi), 1e-3)
    ax.set_ylim(lo - pad * span, hi + pad * span)


SMOOTH_S = 0.5
"""Window (s) of the running mean drawn over the noisy steady-state samples in the zoom panels."""


def _running_mean(t: np.ndarray, y: np.ndarray, window: float = SMOOTH_S) -> np.ndarray:
    """Centred running mean of ``y`` over ``window`` seconds (edges use the samples available)."""
    if len(t) < 3:
        return y
    w = max(1, int(round(window / max(float(np.median(np.diff(t))), 1e-12))))
    if w <= 1:
        return y
    c = np.concatenate([[0.0], np.cumsum(y)])
    lo = np.clip(np.arange(len(y)) - w // 2, 0, len(y))
    hi = np.clip(np.arange(len(y)) + (w - w // 2), 0, len(y))
    return (c[hi] - c[lo]) / (hi - lo)


def _noisy_lines(ax, t, ys, cols, labels=None, t0=None):
    """Raw samples thin and faint, their running mean on top (labels go to the mean)."""
    m = slice(None) if t0 is None else t >= t0 - 0.5 * SMOOTH_S
    for k, y in enumerate(ys):
        ax.plot(t[m], y[m], color=cols[k], lw=0.5, alpha=0.3)
    for k, y in enumerate(ys):
        ax.plot(t[m], _running_mean(t[m], y[m]), color=cols[k], lw=1.4,
                label=None if labels is None else labels[k])


def _save(fig, path, dpi):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return os.fspath(path)


# ---------------------------------------------------------------------------------------------
# Figures 5-10
# ---------------------------------------------------------------------------------------------
def fig5_trajectories(run):
    """3D trajectories of the vehicles, the target path, start (o) and end (square) markers, and
    the final formation."""
    fig = _figure((8.0, 6.8))
    ax = fig.add_subplot(projection="3d")
    cols = _colors(run.n)
    for i in range(run.n):
        p = run.pos[:, i]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=cols[i], lw=1.4, label=_vehicle_label(run, i))
        ax.scatter(*p[0], color=cols[i], marker="o", s=40, depthshade=False)
        ax.scatter(*p[-1], color=cols[i], marker="s", s=40, depthshade=False)
    tp = run.target_pos
    ax.plot(tp[:, 0], tp[:, 1], tp[:, 2], color="k", ls="--", lw=1.2, label="target")
    ax.scatter(*tp[0], color="k", marker="o", s=30, depthshade=False)
    ax.scatter(*tp[-1], color="k", marker="*", s=90, depthshade=False)
    for i, j in run.edges:
        seg = run.pos[-1, [i, j]]
        ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], color="0.3", lw=1.0)
    pts = np.concatenate([run.pos.reshape(-1, 3), tp])
    lo, hi = pts.min(0), pts.max(0)
    ax.set_box_aspect(np.maximum(hi - lo, 0.2 * (hi - lo).max() + 1e-6))
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_zlabel("z (up) [m]")
    ax.set_title(f"Fig. 5 - trajectories ({run.scenario}, {run.t[-1]:.0f} s)\n"
                 "o start, \u25a0 end, \u2605 target at the end, grey: final formation")
    ax.legend(loc="upper left", fontsize=8)
    return fig


def fig6_distance_errors(run):
    """Distance errors e_ij with the funnel walls as distance errors: whole run and a zoom."""
    fig = _figure((9.0, 7.0))
    ax_full, ax_zoom = fig.subplots(2, 1)
    t = run.t
    cols = _colors(len(run.edges))
    lo_w, up_w = run.funnel_error_walls()
    tz = _zoom_start(t)
    zoom_series = []
    for ax in (ax_full, ax_zoom):
        done = set()
        for e in range(len(run.edges)):
            key = round(float(run.edge_d[e]), 9)
            if key in done:
                continue
            done.add(key)
            suffix = f" (d = {run.edge_d[e]:g} m)" if len({round(float(x), 9) for x in run.edge_d}) > 1 else ""
            ax.plot(t, up_w[:, e], color="k", ls="--", lw=1.0, label="funnel walls" + suffix if ax is ax_full else None)
            ax.plot(t, lo_w[:, e], color="k", ls="--", lw=1.0)
            if ax is ax_zoom:
                zoom_series.append(lo_w[:, e])  # the upper wall is off-scale here for most of the zoom
        for e, name in enumerate(run.edge_names):
            ax.plot(t, run.edge_error[:, e], color=cols[e], lw=1.2, label=name if ax is ax_full else None)
        ax.axhline(0.0, color="0.6", lw=0.6)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("e_ij = |p_i - p_j| - d_ij [m]")
        ax.grid(alpha=0.3)
    zoom_series += [run.edge_error[:, e] for e in range(len(run.edges))]
    for sgn in (-1.0, 1.0):
        ax_zoom.axhline(sgn * 0.05, color="tab:gray", ls=":", lw=1.0, label="\u00b10.05 m" if sgn > 0 else None)
    ax_zoom.legend(fontsize=8, loc="upper right")
    ax_full.set_title("Fig. 6 - distance errors and the prescribed-performance funnel")
    ax_full.legend(fontsize=8, ncol=2)
    ax_zoom.set_xlim(tz, t[-1])
    _autoscale_y(ax_zoom, t, zoom_series, tz)
    lo_y, hi_y = ax_zoom.get_ylim()
    ax_zoom.set_ylim(lo_y, max(hi_y, -lo_y))  # symmetric enough to show the upper wall as it closes in
    ax_zoom.set_title(f"zoom: t \u2265 {tz:g} s (walls sqrt(d\u00b2+L)-d and sqrt(d\u00b2+U)-d; upper wall off-scale "
                      "until it closes in)")
    return fig


def _per_axis_figure(run, data, title, ylabels, scale=1.0):
    """3 rows (components) x 2 columns (transient t <= tz, steady state t >= tz), one colour per
    vehicle. The steady-state column shows the raw samples faintly and their running mean."""
    fig = _figure((11.0, 8.0))
    axes = fig.subplots(3, 2, sharex="col")
    t = run.t
    tz = _zoom_start(t)
    cols = _colors(run.n)
    early = t <= tz + 1e-9
    for c in range(3):
        ys = [data[:, i, c] * scale for i in range(run.n)]
        ax_a, ax_b = axes[c]
        for i in range(run.n):
            ax_a.plot(t[early], ys[i][early], color=cols[i], lw=1.0,
                      label=_vehicle_label(run, i) if c == 0 else None)
        _noisy_lines(ax_b, t, ys, cols, t0=tz)
        for ax in (ax_a, ax_b):
            ax.axhline(0.0, color="0.6", lw=0.6)
            ax.grid(alpha=0.3)
        ax_a.set_ylabel(ylabels[c])
        ax_b.set_xlim(tz, t[-1])
        _autoscale_y(ax_b, t, ys, tz)
    axes[2, 0].set_xlabel("t [s]")
    axes[2, 1].set_xlabel("t [s]")
    axes[0, 0].set_title(f"transient: t \u2264 {tz:g} s")
    axes[0, 1].set_title(f"t \u2265 {tz:g} s: samples (faint) and {SMOOTH_S:g} s running mean")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title)
    return fig


def fig7_attitude_errors(run):
    """Attitude tracking errors (phi - phi_d, theta - theta_d, wrap(psi - psi_d)), degrees."""
    return _per_axis_figure(
        run, run.attitude_error, "Fig. 7 - attitude tracking errors (true ZYX angles minus the expert's desired)",
        ["\u03c6 - \u03c6_d [deg]", "\u03b8 - \u03b8_d [deg]", "\u03c8 - \u03c8_d [deg]"], scale=np.degrees(1.0))


def fig8_rate_errors(run):
    """Angular-velocity errors Omega - alpha (body axes), rad/s."""
    return _per_axis_figure(
        run, run.omega_error, "Fig. 8 - angular-velocity errors \u03a9 - \u03b1 (body axes)",
        ["\u03a9_x - \u03b1_x [rad/s]", "\u03a9_y - \u03b1_y [rad/s]", "\u03a9_z - \u03b1_z [rad/s]"])


def fig9_thrust(run, f_max: float | None = None):
    """Commanded collective thrust per vehicle, whole run and a zoom, with hover and f_max."""
    fig = _figure((9.0, 6.5))
    ax_full, ax_zoom = fig.subplots(2, 1)
    t = run.t
    tz = _zoom_start(t)
    cols = _colors(run.n)
    f_lines = sorted(set(np.atleast_1d(run.extra.get("f_max", [] if f_max is None else [f_max])).tolist()))
    hover_lines = sorted(set(np.atleast_1d(run.extra.get("hover_thrust", [])).tolist()))
    for i in range(run.n):
        ax_full.plot(t, run.thrust[:, i], color=cols[i], lw=1.0, label=_vehicle_label(run, i))
    _noisy_lines(ax_zoom, t, [run.thrust[:, i] for i in range(run.n)], cols, t0=tz)
    for ax in (ax_full, ax_zoom):
        for k, hv in enumerate(hover_lines):
            ax.axhline(hv, color="0.4", ls=":", lw=1.0, label="hover m g" if (ax is ax_full and k == 0) else None)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("thrust f [N]")
        ax.grid(alpha=0.3)
    for k, fm in enumerate(f_lines):
        ax_full.axhline(fm, color="k", ls="--", lw=1.0, label="f_max" if k == 0 else None)
    ax_full.set_title("Fig. 9 - collective thrust")
    ax_full.legend(fontsize=8, ncol=2)
    ax_zoom.set_xlim(tz, t[-1])
    _autoscale_y(ax_zoom, t, [run.thrust[:, i] for i in range(run.n)], tz)
    ax_zoom.set_title(f"zoom: t \u2265 {tz:g} s, samples (faint) and {SMOOTH_S:g} s running mean")
    return fig


def fig10_torques(run):
    """Commanded body torques per vehicle and axis, N m."""
    return _per_axis_figure(run, run.torque, "Fig. 10 - body torques",
                            ["\u03c4_x [N m]", "\u03c4_y [N m]", "\u03c4_z [N m]"])


def plot_expert_run(run, out_dir, *, dpi: int = 120) -> list[str]:
    """Write the six figures of ``run`` (an :class:`~quadformation_env.evaluation.ExpertRun`) as
    PNGs into ``out_dir`` (file names in :data:`FIGURE_FILES`); returns the paths."""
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
    return paths


# ---------------------------------------------------------------------------------------------
# Monte Carlo
# ---------------------------------------------------------------------------------------------
def plot_monte_carlo(result, path, *, dpi: int = 120) -> str:
    """Histograms of settle time, min inter-agent distance, min b3_z and the interception error
    over the last 10 s, from a :class:`~quadformation_env.evaluation.MonteCarloResult`."""
    fig = _figure((10.0, 7.5))
    axes = fig.subplots(2, 2)
    s = result.summary()
    settle = result.settle_time[np.isfinite(result.settle_time)]
    n_never = int(np.sum(~np.isfinite(result.settle_time)))
    panels = [
        (axes[0, 0], settle, "settle time (all |e_ij| < 0.05 m for good) [s]",
         f"{len(settle)} settled, {n_never} not settled at the end", None),
        (axes[0, 1], result.min_distance, "min inter-agent distance, all pairs [m]",
         f"min {np.nanmin(result.min_distance):.3f} m", (result.settings.get("collision_distance_m"), "d_c")),
        (axes[1, 0], result.min_b3z, "min cos\u03c6 cos\u03b8 (b3_z) over the run",
         f"min {np.nanmin(result.min_b3z):.3f}", (0.0, "overturn")),
        (axes[1, 1], result.interception_error_last10s, "leader interception error, mean over the last 10 s [m]",
         "", None),
    ]
    ok = np.asarray(result.success, dtype=bool)
    for ax, data, xlabel, note, line in panels:
        data = np.asarray(data, dtype=np.float64)
        fin = np.isfinite(data)
        if fin.any():
            bins = np.histogram_bin_edges(data[fin], bins=min(40, max(5, int(fin.sum()) // 4)))
            ax.hist([data[fin & ok], data[fin & ~ok]], bins=bins, stacked=True, color=["tab:blue", "tab:red"],
                    alpha=0.85, edgecolor="white", label=["success", "violation / not settled"])
        else:
            ax.text(0.5, 0.5, "no finite values", ha="center", va="center", transform=ax.transAxes)
        if line is not None and line[0] is not None:
            ax.axvline(line[0], color="k", ls="--", lw=1.2, label=line[1])
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
        if note:
            ax.set_title(note, fontsize=9)
    viol = ", ".join(f"{k} {v}" for k, v in s["runs_violating"].items())
    st = result.settings
    fig.suptitle(
        f"Monte Carlo: {result.runs} runs of '{result.scenario}', {st.get('duration_s', 0):g} s, jitter "
        f"\u00b1{st.get('position_jitter_m', 0):g} m, tilt \u2264 {st.get('max_tilt_deg', 0):g}\u00b0 - success "
        f"{100 * (s['success_rate'] or 0):.1f} %\nruns violating: {viol}; initial draws rejected (outside the "
        f"funnel): {s['initial_draws_rejected']}"
    )
    return _save(fig, os.fspath(path), dpi)
