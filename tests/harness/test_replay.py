"""Replays of a rollout: the fixed-camera ``rgb_array`` frames, MP4 videos and the interactive
HTML replay (a slow test opens it in headless Chromium)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess

import numpy as np
import pytest

pytest.importorskip("matplotlib")

import quadformation_env as qf  # noqa: E402
from quadformation_env.envs.render import edge_legend, frame_indices, funnel_margin  # noqa: E402
from quadformation_env.harness.evaluation import run_expert  # noqa: E402

CHROMIUM = "/usr/bin/chromium"


@pytest.fixture(scope="module")
def run():
    return run_expert("paper", duration=1.0)


def test_rgb_array_camera_is_fixed_and_the_legend_explains_the_colours():
    env = qf.parallel_env("paper", render_mode="rgb_array", duration=1.0)
    obs, _ = env.reset(seed=0)
    expert = qf.ExpertPolicy(env)
    first = env.render()
    ax = env._renderer.ax
    limits = (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())
    for _ in range(250):
        obs, *_ = env.step(expert(obs))
    last = env.render()
    assert (ax.get_xlim(), ax.get_ylim(), ax.get_zlim()) == limits  # the camera did not follow the swarm
    assert first.shape == last.shape and np.any(first != last)
    lim = np.array(limits)
    path = env.scenario.target.position(np.linspace(0.0, env.scenario.duration, 50))
    for p in (env.core.x[0, :, 0:3], path):
        assert np.all((p >= lim[:, 0]) & (p <= lim[:, 1]))
    labels = [t.get_text() for lg in env._renderer.fig.legends for t in lg.get_texts()]
    assert all(text in labels for _, text in edge_legend(env.scenario)) and "leader" in labels and "target" in labels
    env.close()


def test_funnel_margin_is_the_envs_margin_funnel():
    env = qf.parallel_env("paper")
    obs, _ = env.reset(seed=0)
    expert = qf.ExpertPolicy(env)
    for _ in range(3):
        obs, _, _, _, infos = env.step(expert(obs))
    margin = funnel_margin(env.scenario, env.core.t[0], env.core.x[0, :, 0:3])
    for k, agent in enumerate(env.possible_agents):  # the env's: the worst over the step's physics steps
        mine = min(m for m, edge in zip(margin, env.scenario.graph.edges, strict=True) if k in edge)
        assert infos[agent]["margin_funnel"] <= mine < infos[agent]["margin_funnel"] + 1e-3


def test_video_has_one_frame_every_40_ms(run, tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v2 as imageio

    from quadformation_env.envs.render import write_video

    path, frames = write_video(str(tmp_path / "run.mp4"), qf.make_scenario("paper"), run.t, run.pos, run.rot,
                               run.target_pos)
    assert frames == int(np.floor((run.t[-1] - run.t[0]) * 25 + 1e-9)) + 1 == len(frame_indices(run.t, 25))
    reader = imageio.get_reader(path)
    assert reader.count_frames() == frames and reader.get_meta_data()["fps"] == 25


def test_frame_indices_are_real_time():
    t = np.arange(0, 1001) * 0.002
    np.testing.assert_array_equal(frame_indices(t, 25), np.arange(0, 1001, 20))
    ties = np.repeat(np.arange(11), 2)[:-1]  # a frame half-way between two samples shows the earlier
    np.testing.assert_array_equal(frame_indices(np.arange(0, 11) * 0.2, 10), ties)


def write_replay(run, path):
    pytest.importorskip("plotly")
    from quadformation_env.harness.replay import write_replay

    return write_replay(path, qf.make_scenario("paper"), run.t, run.pos, run.target_pos)


def test_replay_is_one_self_contained_file(run, tmp_path):
    html = open(write_replay(run, tmp_path / "replay.html")).read()
    assert not re.search(r"<script[^>]+src=", html)  # plotly.js inline: opens offline
    figure = html[html.index("Plotly.newPlot"):]
    assert figure.count('"traces":') == len(frame_indices(run.t, 10, include_last=True))  # 0.1 s apart, and the end
    assert os.path.getsize(tmp_path / "replay.html") < 8e6


def _screenshot(url: str, png, profile) -> str:
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={profile}", f"--screenshot={png}", "--window-size=1200,900",
           "--virtual-time-budget=10000", "--enable-logging=stderr", "--v=0", url]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert os.path.isfile(png), proc.stderr[-3000:]
    return proc.stderr


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists(CHROMIUM),
                    reason=f"needs Debian's chromium at {CHROMIUM} (apt-get install -y chromium)")
def test_replay_renders_and_animates_in_headless_chromium(tmp_path):
    from PIL import Image

    run = run_expert("paper", duration=5.0)
    page = write_replay(run, tmp_path / "replay.html")
    html = open(page).read()
    last = f"{run.t[frame_indices(run.t, 10, include_last=True)[-1]]:.1f}"  # the name of the last frame
    animated = tmp_path / "animated.html"  # the same page moved to its last frame once loaded
    animated.write_text(html.replace("</body>", """<script>window.addEventListener("load", function () {
      var div = document.getElementsByClassName("plotly-graph-div")[0];
      Plotly.animate(div, ["LAST"], {frame: {duration: 0, redraw: true}, transition: {duration: 0}, mode: "immediate"});
    });</script></body>""".replace("LAST", last)))
    shots = []
    for name, url in (("first", f"file://{page}"), ("last", f"file://{animated}")):
        log = _screenshot(url, tmp_path / f"{name}.png", tmp_path / f"profile_{name}")
        console = [ln for ln in log.splitlines() if ":CONSOLE" in ln]
        bad = [ln for ln in console if re.search(r"Uncaught|Error|WARN|WebGL is not supported", ln)]
        assert not bad, "\n".join(bad)
        img = np.asarray(Image.open(tmp_path / f"{name}.png").convert("RGB"))
        colours, counts = np.unique(img.reshape(-1, 3), axis=0, return_counts=True)
        assert len(colours) > 200 and counts.max() < 0.9 * counts.sum()  # a drawn scene, not a blank page
        shots.append(img)
    assert np.mean(np.any(shots[0] != shots[1], axis=-1)) > 0.002  # the frames move the swarm
    shutil.rmtree(tmp_path / "profile_first", ignore_errors=True)
