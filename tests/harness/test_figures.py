"""The figures, checked numerically on small synthetic data (matplotlib's Agg backend, no
rollout): on log axes every plotted value is positive, no legend covers a line's points or a
bar, count bands stay within [0, episodes], curves that coincide stay distinguishable, the
paper figures' marks (peaks, minima, end markers, 3D tick labels) are readable; the HTML
replay's slider reaches the last sample, and the video's camera follows the swarm."""

from __future__ import annotations

import json
import re
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("matplotlib")

import matplotlib  # noqa: E402

matplotlib.use("Agg")

from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
from mpl_toolkits.mplot3d import Axes3D  # noqa: E402

import quadformation_env as qf  # noqa: E402
from quadformation_env.envs.render import (  # noqa: E402
    SwarmRenderer,
    _in_view,
    follow_limits,
    frame_indices,
    video_limits,
)
from quadformation_env.harness import plotting, rl_eval  # noqa: E402

EPISODES = 8


# ---------------------------------------------------------------------------------------------
# Checks
# ---------------------------------------------------------------------------------------------
def _renderer(fig):
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def _legends(fig):
    return [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None] + list(fig.legends)


def _band_vertices(ax) -> np.ndarray:
    """``(K, 2)`` data coordinates of every fill_between band of ``ax``."""
    pts = [p.vertices for c in ax.collections if isinstance(c, PolyCollection) for p in c.get_paths()]
    return np.concatenate(pts) if pts else np.zeros((0, 2))


def assert_log_axes_positive(fig) -> int:
    """(a) every line and band y-value on a log axis is > 0; returns the number of log axes."""
    count = 0
    for ax in fig.axes:
        if isinstance(ax, Axes3D) or ax.get_yscale() != "log":
            continue
        count += 1
        for line in ax.get_lines():
            y = np.asarray(line.get_ydata(), dtype=np.float64)
            y = y[np.isfinite(y)]
            assert np.all(y > 0.0), (ax.get_title(), line.get_label(), y.min())
        band = _band_vertices(ax)[:, 1]
        assert np.all(band[np.isfinite(band)] > 0.0), ax.get_title()
        for patch in ax.patches:
            if isinstance(patch, Rectangle):
                assert patch.get_y() > 0.0 and patch.get_y() + patch.get_height() > 0.0, ax.get_title()
    return count


def assert_legends_cover_no_data(fig) -> None:
    """(b) no legend's box holds a drawn data point of any line, or overlaps a bar (2D axes), or a 3D axes."""
    r = _renderer(fig)
    for legend in _legends(fig):
        box = legend.get_window_extent(r)
        for ax in fig.axes:
            if isinstance(ax, Axes3D):
                assert not box.overlaps(ax.get_window_extent(r)), ax.get_title()
                continue
            inside_axes = ax.get_window_extent(r)
            for line in ax.get_lines():
                xy = np.column_stack([np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)])
                xy = xy[np.all(np.isfinite(xy), axis=1)]
                if not len(xy):
                    continue
                d = ax.transData.transform(xy)
                shown = ((d[:, 0] >= inside_axes.x0) & (d[:, 0] <= inside_axes.x1)
                         & (d[:, 1] >= inside_axes.y0) & (d[:, 1] <= inside_axes.y1))
                hit = (shown & (d[:, 0] >= box.x0) & (d[:, 0] <= box.x1) & (d[:, 1] >= box.y0)
                       & (d[:, 1] <= box.y1))
                assert not hit.any(), (ax.get_title(), line.get_label(), int(hit.sum()))
            for patch in ax.patches:
                if isinstance(patch, Rectangle) and patch.get_height() != 0:
                    assert not box.overlaps(patch.get_window_extent(r)), (ax.get_title(), "a bar under the legend")


# ---------------------------------------------------------------------------------------------
# Learning curves (rl_eval.learning_curves_figure)
# ---------------------------------------------------------------------------------------------
def _write_run(folder, steps, ret, icpt, form, failed, reward=(), seeds=EPISODES):
    folder.mkdir(parents=True)
    with open(folder / "progress.csv", "w") as fh:
        fh.write("time/total_timesteps,rollout/ep_rew_mean\n")
        for s, r in zip(steps, ret, strict=True):
            fh.write(f"{s},{r}\n")
    rows = [{"timesteps": int(s), "selection_key": [0, 0, 0, 0], "episodes": seeds, "interception_ss_m": float(i),
             "formation_ss_m": float(f), "failed_episodes": int(k)}
            for s, i, f, k in zip(steps, icpt, form, failed, strict=True)]
    (folder / "evaluations.json").write_text(json.dumps(rows))
    (folder / "config.json").write_text(json.dumps({"algo": "ippo", "scenario": "paper", "action_mode": "velocity",
                                                    "reward": list(reward), "reward_target": None,
                                                    "eval_seeds": list(range(seeds))}))
    return str(folder)


@pytest.fixture(scope="module")
def curve_runs(tmp_path_factory):
    """Three groups of three runs: IPPO and MAPPO with identical curves (one would hide the other),
    a third trained on another reward; errors spread over two decades between the runs (mean - std
    < 0), failed episodes from 0 to 8 of 8 (mean +- std outside [0, 8])."""
    root = tmp_path_factory.mktemp("curves")
    steps = np.arange(0, 11) * 1000
    groups: dict[str, list[str]] = {"ippo (velocity)": [], "mappo (velocity)": [],
                                    "ippo (velocity, target=1.2 target_share=0)": []}
    spread = (0.05, 1.0, 20.0)
    for k, scale in enumerate(spread):
        icpt = scale * 10.0 * np.exp(-steps / 4000.0) + 0.001 * scale
        form = scale * np.exp(-steps / 3000.0) + 0.0005
        failed = np.array([EPISODES if k == 2 else 0] * len(steps))
        failed[: 3 * (k + 1)] = EPISODES
        ret = -50.0 + 5.0 * k + steps / 400.0
        for label, reward in (("ippo (velocity)", ()), ("mappo (velocity)", ())):
            groups[label].append(_write_run(root / f"{label[:5]}_{k}", steps, ret, icpt, form, failed, reward))
        groups["ippo (velocity, target=1.2 target_share=0)"].append(_write_run(
            root / f"task_{k}", steps, 10.0 * ret, icpt, form, failed, ("target=1.2", "target_share=0")))
    return groups


def test_learning_curves_bands_and_legend(curve_runs, tmp_path):
    fig = rl_eval.learning_curves_figure(curve_runs)
    assert assert_log_axes_positive(fig) == 2  # interception and formation errors
    assert_legends_cover_no_data(fig)
    counts = [ax for ax in fig.axes if "failed episodes" in ax.get_title()]
    assert len(counts) == 1
    band = _band_vertices(counts[0])[:, 1]
    lines = np.concatenate([ln.get_ydata() for ln in counts[0].get_lines()])
    assert band.min() >= 0.0 and band.max() <= EPISODES and lines.min() >= 0.0 and lines.max() <= EPISODES
    assert f"of {EPISODES}" in counts[0].get_title()
    # the file is written through the same figure
    assert rl_eval.plot_learning_curves(curve_runs, str(tmp_path / "lc.png")).endswith("lc.png")


def test_learning_curves_returns_under_different_rewards_get_their_own_axes(curve_runs):
    fig = rl_eval.learning_curves_figure(curve_runs)
    returns = [ax for ax in fig.axes if "return" in ax.get_title()]
    assert len(returns) == 2
    titles = [" ".join(ax.get_title().split()) for ax in returns]
    assert any("trained on paper RewardWeights, target=1.2 target_share=0" in t for t in titles)
    assert any(t.count("trained on paper RewardWeights") == 1 and "target=1.2" not in t for t in titles)
    # each return panel holds only the groups trained on its reward
    per_panel = sorted(len(ax.get_lines()) for ax in returns)
    assert per_panel == [1, 2]


def test_learning_curves_that_coincide_stay_distinguishable(curve_runs):
    fig = rl_eval.learning_curves_figure(curve_runs)
    ax = next(a for a in fig.axes if "interception" in a.get_title())
    lines = ax.get_lines()
    assert len(lines) == 3
    styles = {(ln.get_color(), str(ln.get_linestyle()), ln.get_marker()) for ln in lines}
    assert len(styles) == 3 and len({ln.get_color() for ln in lines}) == 3
    assert len({ln.get_marker() for ln in lines}) == 3 and len({str(ln.get_linestyle()) for ln in lines}) == 3
    # IPPO and MAPPO have the same data: their markers sit at different samples, so both show
    ippo, mappo = lines[0], lines[1]
    np.testing.assert_array_equal(ippo.get_ydata(), mappo.get_ydata())
    n = len(ippo.get_xdata())
    marked = [set(range(n)[ln.get_markevery()[0]::ln.get_markevery()[1]]) for ln in (ippo, mappo)]
    assert marked[0].isdisjoint(marked[1])
    assert all(0 < ln.get_alpha() <= 1 for ln in lines)


# ---------------------------------------------------------------------------------------------
# Bars (rl_eval.bars_figure)
# ---------------------------------------------------------------------------------------------
def _policy(label, scale, violated, n=6, seed=0):
    rng = np.random.default_rng(seed)
    metrics = {m: np.ones(n) for m in rl_eval.FLOAT_METRICS}
    for key in ("interception_ss_m", "formation_ss_m", "formation_rms_m"):
        metrics[key] = scale * rng.lognormal(0.0, 0.8, n)
    metrics.update({m: np.zeros(n, dtype=bool) for m in rl_eval.BOOL_METRICS})
    metrics["violated_any"][:violated] = True
    return rl_eval.PolicyEval(label, {}, tuple(range(n)), metrics, ["truncated"] * n, duration=60.0)


@pytest.fixture(scope="module")
def bar_result():
    pols = {"expert": _policy("expert", 0.003, 0), "ippo": _policy("ippo", 1.5, 6, seed=1),
            "mappo": _policy("mappo", 3.0, 3, seed=2), "random": _policy("random", 30.0, 6, seed=3)}
    return rl_eval.EvalResult(scenario="paper", seeds=tuple(range(6)), duration=60.0, metric_dt=0.02,
                              steady_window=10.0, policies=pols)


def test_bars_errors_on_log_axes_and_the_legend_outside(bar_result):
    fig = rl_eval.bars_figure(bar_result)
    assert assert_log_axes_positive(fig) == 3  # the three errors; the violation rate stays linear
    assert_legends_cover_no_data(fig)
    r = _renderer(fig)
    for ax in fig.axes:
        bars = [p for p in ax.patches if isinstance(p, Rectangle)]
        assert len(bars) == 4
        if ax.get_yscale() == "log":  # the expert's 3 mm bar is not flattened beside the random policy's 30 m
            heights = [p.get_window_extent(r).height for p in bars]
            assert min(heights) > 0.1 * max(heights) and min(heights) > 10.0
            lo, hi = ax.get_ylim()
            assert lo > 0.0 and all(lo <= p.get_y() + p.get_height() <= hi for p in bars)
        else:
            assert ax.get_ylim()[0] == 0.0 and ax.get_ylim()[1] >= 1.0
    legend = fig.legends[0].get_window_extent(r)
    assert all(not legend.overlaps(ax.get_window_extent(r)) for ax in fig.axes)


# ---------------------------------------------------------------------------------------------
# The paper figures (plotting.fig5 ... fig10) on a synthetic run
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def run():
    """25 s at 10 ms, 3 vehicles converging from 10 m apart onto a 1 m triangle around a target on
    a circle; a -378 N m torque spike at t = 0, a thrust dip at 4.3 s."""
    rng = np.random.default_rng(0)
    t = np.arange(0, 2500) * 0.01
    w = 0.3
    tp = np.stack([2.0 * np.sin(w * t), 2.0 - 2.0 * np.cos(w * t), 10.0 + 0.0 * t], axis=1)
    off = np.array([[0.5, -0.29, 0.0], [-0.5, -0.29, 0.0], [0.0, 0.58, 0.0]])
    p0 = np.array([[-5.0, -2.0, 0.0], [10.0, 3.0, 0.0], [10.0, -3.0, 0.0]])
    decay = np.exp(-t / 2.0)[:, None, None]
    pos = tp[:, None] + off[None] + (p0 - tp[0] - off)[None] * decay
    n = 3
    spike = np.exp(-t / 0.05)
    torque = rng.normal(0.0, 0.5, (len(t), n, 3))
    torque[:, 2, 0] += -378.0 * spike
    torque[:, 1, 1] += 284.0 * spike
    thrust = 80.0 + (60.0 * np.exp(-t) * np.sin(3 * t))[:, None] + rng.normal(0.0, 2.0, (len(t), n))
    thrust[:, 0] -= 40.0 * np.exp(-((t - 4.3) / 0.05) ** 2)
    att = np.radians(80.0) * spike[:, None, None] * np.ones((1, n, 3)) + rng.normal(0.0, 0.01, (len(t), n, 3))
    return SimpleNamespace(scenario="synthetic", n=n, leader=2, t=t, pos=pos, target_pos=tp,
                           edges=np.array([[0, 1], [0, 2], [1, 2]]), edge_d=np.ones(3), thrust=thrust, torque=torque,
                           attitude_error=att, omega_error=att * 3.0,
                           extra={"f_max": [160.7] * n, "hover_thrust": [80.4] * n})


@pytest.mark.parametrize("name", ["fig7_attitude_errors", "fig8_rate_errors", "fig10_torques"])
def test_per_axis_figures_are_3_by_3_with_every_vehicle_and_the_peak_clear_of_the_axes(run, name):
    fig = getattr(plotting, name)(run)
    assert len(fig.axes) == 9  # components x (initial transient, acquisition, steady state)
    assert_legends_cover_no_data(fig)
    r = _renderer(fig)
    for ax in fig.axes:
        # every vehicle is a line of its own colour and style in every panel
        means = [ln for ln in ax.get_lines() if ln.get_linestyle() not in ("None", "none") and len(ln.get_xdata()) > 2]
        assert len({(ln.get_color(), str(ln.get_linestyle())) for ln in means}) == run.n, ax.get_title()
        assert ax.title.get_fontsize() >= 10 and ax.xaxis.label.get_fontsize() >= 10
    for ax in fig.axes[::3]:  # the initial-transient panels: the peak marked, inside the axes, off its spines
        peak = [ln for ln in ax.get_lines() if ln.get_marker() == "o" and len(ln.get_xdata()) == 1]
        assert len(peak) == 1 and "peak" in ax.get_title()
        x, y = ax.transData.transform(np.column_stack([peak[0].get_xdata(), peak[0].get_ydata()]))[0]
        box = ax.get_window_extent(r)
        assert min(x - box.x0, box.x1 - x, y - box.y0, box.y1 - y) > 4.0, ax.get_title()
    if name == "fig10_torques":  # the spike, as printed: the sample of largest |tau_x|
        peak = run.torque[np.argmax(np.abs(run.torque[:, :, 0]).max(axis=1)), :, 0]
        assert f"peak {peak[np.argmax(np.abs(peak))]:.3g} N m" in fig.axes[0].get_title()


def test_fig9_legend_outside_and_the_lowest_thrust_marked(run):
    fig = plotting.fig9_thrust(run)
    assert_legends_cover_no_data(fig)
    labels = [t.get_text() for lg in _legends(fig) for t in lg.get_texts()]
    k = int(np.argmin(run.thrust[run.t <= 10.0 + 1e-9, 0]))
    low = float(run.thrust[k, 0])
    assert any(f"{low:.3g} N (vehicle 1" in lb for lb in labels), labels
    top = fig.axes[0]
    marker = [ln for ln in top.get_lines() if ln.get_marker() == "v"]
    assert len(marker) == 1 and marker[0].get_ydata()[0] == pytest.approx(low)


def test_fig5_tick_labels_apart_and_the_end_markers_apart_in_the_zoom(run):
    fig = plotting.fig5_trajectories(run)
    assert_legends_cover_no_data(fig)
    r = _renderer(fig)
    ax3d = fig.axes[0]
    assert isinstance(ax3d, Axes3D)
    for axis in (ax3d.xaxis, ax3d.yaxis, ax3d.zaxis):
        boxes = [lb.get_window_extent(r) for lb in axis.get_ticklabels() if lb.get_visible() and lb.get_text()]
        assert 2 <= len(boxes) <= 6
        for a, b in zip(boxes, boxes[1:], strict=False):
            assert not a.overlaps(b), "3D tick labels run together"
    zoom = fig.axes[2]
    assert "zoom" in zoom.get_title()
    ends = [ln for ln in zoom.get_lines() if ln.get_marker() == "s"]
    assert len(ends) == run.n
    d = np.array([zoom.transData.transform((ln.get_xdata()[0], ln.get_ydata()[0])) for ln in ends])
    size = max(ln.get_markersize() for ln in ends) * fig.dpi / 72.0
    gaps = [np.linalg.norm(d[i] - d[j]) for i in range(run.n) for j in range(i + 1, run.n)]
    assert min(gaps) > 2.0 * size  # the final formation's end markers do not pile up
    box = zoom.get_window_extent(r)
    assert np.all((d[:, 0] > box.x0) & (d[:, 0] < box.x1) & (d[:, 1] > box.y0) & (d[:, 1] < box.y1))


# ---------------------------------------------------------------------------------------------
# Replay and video
# ---------------------------------------------------------------------------------------------
def _synthetic_track(duration=10.0, dt=0.002):
    t = np.arange(0, round(duration / dt)) * dt  # a log of a 10 s run: its last sample at 9.998 s
    tri = np.array([[0.5, -0.29, 0.0], [-0.5, -0.29, 0.0], [0.0, 0.58, 0.0]])
    spread = 1.0 + 9.0 * np.exp(-t / 1.5)  # 10 m apart at the start, 1 m once formed
    centre = np.stack([0.5 * t, 0.2 * t, 10.0 + 0.0 * t], axis=1)
    pos = centre[:, None] + spread[:, None, None] * tri[None]
    return t, pos, centre


def test_the_replay_slider_reaches_the_last_sample(tmp_path):
    pytest.importorskip("plotly")
    from quadformation_env.harness.replay import write_replay

    t, pos, centre = _synthetic_track()
    assert t[-1] == pytest.approx(9.998)
    frames = frame_indices(t, 10.0, include_last=True)
    assert frames[-1] == len(t) - 1 and t[frame_indices(t, 10.0)[-1]] == pytest.approx(9.9)
    html = open(write_replay(tmp_path / "r.html", qf.make_scenario("paper"), t, pos, centre)).read()
    figure = html[html.index("Plotly.newPlot"):]
    assert figure.count('"traces":') == len(frames) == 101
    steps = re.findall(r'"label":"(\d+\.\d)","method":"animate"', figure)
    assert len(steps) == len(frames) and float(steps[-1]) == pytest.approx(t[-1], abs=0.05)
    assert steps[-1] == "10.0"


def test_the_video_camera_follows_the_swarm_and_fits_the_formation():
    sc = qf.make_scenario("paper")
    t, pos, _ = _synthetic_track()
    at = frame_indices(t, 25)
    lim = video_limits(sc, t, pos, at)
    assert lim.shape == (len(at), 3, 2)
    span = lim[:, :, 1] - lim[:, :, 0]
    np.testing.assert_allclose(span, span[:, :1] * np.ones((1, 3)), rtol=1e-12)  # a cube: equal scale
    np.testing.assert_allclose(lim.mean(axis=2), pos[at].mean(axis=1), atol=1e-12)  # centred on the centroid
    inside = (pos[at] >= lim[:, None, :, 0]) & (pos[at] <= lim[:, None, :, 1])
    assert inside.all()  # every vehicle in view at every frame
    margin = 0.5 * max(sc.graph.distances) + 0.5
    radius = np.linalg.norm(pos - pos.mean(axis=1, keepdims=True), axis=-1).max(axis=1)
    # once formed (1 m triangle, radius 0.58 m), the view is the formation plus the margin, not the 10 m start
    late = t[at] > 8.0
    np.testing.assert_allclose(0.5 * span[late, 0], radius[at][late].max() + margin, rtol=0.05)
    assert 0.5 * span[late, 0].max() < 0.25 * 0.5 * span[0, 0]
    # the fit is over a window around the frame: at the start it covers the spread 2 s later too
    ref = follow_limits(t, pos, at, window=0.0, margin=margin)
    assert np.all(span >= ref[:, :, 1] - ref[:, :, 0] - 1e-12)


def test_a_target_off_view_is_marked_at_the_views_edge():
    lim = np.array([[-1.0, 1.0], [-1.0, 1.0], [9.0, 11.0]])
    p, off = _in_view(np.array([0.5, 0.0, 10.0]), lim)
    assert not off and np.allclose(p, [0.5, 0.0, 10.0])
    p, off = _in_view(np.array([5.0, 1.0, 10.0]), lim)
    assert off and p[0] == pytest.approx(1.0) and p[1] == pytest.approx(0.2)  # on the face, towards the target
    sc = qf.make_scenario("paper")
    ren = SwarmRenderer(sc, follow=True)
    try:
        pos = np.array([[0.5, -0.29, 10.0], [-0.5, -0.29, 10.0], [0.0, 0.58, 10.0]])
        ren.set_limits(lim)
        frame = ren.draw_state(20.0, pos, target=np.array([6.0, 0.0, 10.0]))
        assert frame.ndim == 3
        star = ren._artists["target"]
        x, y, z = (np.asarray(v)[0] for v in star.get_data_3d())
        assert np.all((np.array([x, y, z]) >= lim[:, 0] - 1e-9) & (np.array([x, y, z]) <= lim[:, 1] + 1e-9))
        assert star.get_markerfacecolor() == "none"
        assert "target off view, 6.0 m" in ren._artists["time"].get_text()
        labels = [t.get_text() for lg in ren.fig.legends for t in lg.get_texts()]
        assert any("target off view" in lb for lb in labels)
        ren.set_limits(np.array([[-10.0, 10.0], [-10.0, 10.0], [0.0, 20.0]]))
        ren.draw_state(20.0, pos, target=np.array([6.0, 0.0, 10.0]))
        assert "off view" not in ren._artists["time"].get_text() and star.get_markerfacecolor() != "none"
    finally:
        ren.close()

