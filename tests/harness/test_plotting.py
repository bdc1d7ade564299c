"""The figures a reader sees: every axes labelled (with units) and titled, every line explained
by a legend, the defects a reader reported fixed (Fig. 6's zoom shows both funnel walls, the
initial transient has its own panel, the 3D view has equal scale)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from mpl_toolkits.mplot3d import Axes3D  # noqa: E402

from quadformation_env.harness import plotting, rl_eval  # noqa: E402
from quadformation_env.harness.evaluation import monte_carlo, run_expert  # noqa: E402
from quadformation_env.harness.policies import expert_spec, hover_spec  # noqa: E402


def assert_readable(fig) -> None:
    """Each axes: a title and non-empty axis labels (x, y, and z in 3D); a figure with more than
    one line: at least one legend, and no legend entry without a label."""
    for ax in fig.axes:
        name = f"axes {ax.get_title()!r} of figure {fig.get_suptitle() or fig.axes[0].get_title()!r}"
        assert ax.get_title().strip(), name + ": no title"
        assert ax.get_xlabel().strip() and ax.get_ylabel().strip(), name + ": an axis has no label"
        if isinstance(ax, Axes3D):
            assert ax.get_zlabel().strip(), name + ": no z label"
    lines = sum(len(ax.get_lines()) for ax in fig.axes)
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None] + list(fig.legends)
    if lines > 1:
        assert legends, "several lines and no legend"
    for legend in legends:
        labels = [t.get_text() for t in legend.get_texts()]
        assert labels and all(lb.strip() and not lb.startswith("_") for lb in labels), labels


@pytest.fixture(scope="module")
def run():
    return run_expert("paper", duration=3.0)


@pytest.mark.parametrize("name", ["fig5_trajectories", "fig6_distance_errors", "fig7_attitude_errors",
                                  "fig8_rate_errors", "fig9_thrust", "fig10_torques"])
def test_expert_figures_are_labelled(run, name):
    assert_readable(getattr(plotting, name)(run))


def test_fig6_zoom_shows_both_walls_and_the_band(run):
    fig = plotting.fig6_distance_errors(run)
    zoom = fig.axes[1]
    labels = [t.get_text() for t in zoom.get_legend().get_texts()]
    assert any("upper funnel wall" in lb for lb in labels) and any("lower funnel wall" in lb for lb in labels)
    assert any("0.05 m" in lb for lb in labels)
    lo_w, up_w = run.funnel_error_walls()
    t0, t1 = zoom.get_xlim()
    m = (run.t >= t0) & (run.t <= t1)
    y0, y1 = zoom.get_ylim()
    assert y0 <= lo_w[m].min() and up_w[m].max() <= y1  # both walls in view over the whole zoom


def test_transient_panels_and_per_vehicle_columns(run):
    fig = plotting.fig8_rate_errors(run)
    assert len(fig.axes) == 9  # a row per component: first second, acquisition, steady state
    assert fig.axes[0].get_xlim()[1] <= plotting.FIRST_S
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert all(any(f"vehicle {i + 1}" in t for t in labels) for i in range(run.n))  # every vehicle a line


def test_fig5_has_equal_scale(run):
    ax = plotting.fig5_trajectories(run).axes[0]
    spans = np.array([np.diff(ax.get_xlim())[0], np.diff(ax.get_ylim())[0], np.diff(ax.get_zlim())[0]])
    np.testing.assert_allclose(ax.get_box_aspect() / ax.get_box_aspect()[0], spans / spans[0], rtol=1e-6)


def test_monte_carlo_figure_is_labelled():
    assert_readable(plotting.fig_monte_carlo(monte_carlo("paper", runs=4, duration=0.5)))


@pytest.fixture(scope="module")
def evaluation():
    return rl_eval.evaluate({"expert": expert_spec(), "hover": hover_spec()}, "paper",
                            seeds=rl_eval.held_out_seeds(2), duration=1.0)


def test_evaluation_figures_are_labelled(evaluation):
    bars = rl_eval.bars_figure(evaluation, (*rl_eval.BAR_METRICS, "a_metric_without_title_m"))
    assert_readable(bars)
    titles = [ax.get_title() for ax in bars.axes]
    assert "interception_ss_m" not in titles and "violated_any" not in titles
    assert bars.axes[-1].get_title() == "a metric without title" and bars.axes[-1].get_ylabel().endswith("[m]")
    assert_readable(rl_eval.trajectories_figure(evaluation))


def test_metric_titles_fall_back_to_the_key():
    assert rl_eval.metric_title("interception_ss_m", 10.0)[0].endswith("last 10 s")
    assert rl_eval.metric_title("drift_mps") == ("drift", "drift [m/s]")
    assert rl_eval.metric_title("violated_geofence")[1] == "fraction of episodes"
    assert rl_eval.metric_title("safety_intervened_rate") == ("safety intervened rate", "fraction")
