"""The scripts' command-line errors (``quadformation_env.harness.cli.run_main``), through subprocess
runs of the real scripts: one line ``<script>: error: <message naming the flag>`` with exit
status 2, the traceback with ``--debug`` / ``QUADFORMATION_DEBUG=1``, ``interrupted`` (130) with
the resume command of a training run, unwritable outputs refused before any simulation, the
replay and video writers' refusal of a rollout with no finite sample, the reason why nothing was
left to evaluate, the bounded wait for an unreachable Ray cluster, and every ``--help`` stating
each default once.
"""

from __future__ import annotations

import importlib.util
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _scripts import load_script

from quadformation_env.harness import cli

ROOT = Path(__file__).resolve().parents[2]
SCENARIO_LIST = "choose from paper, tetrahedron, k5"
HAS_RAY = importlib.util.find_spec("ray") is not None


def run(script: str, *args: str, cwd: Path, env: dict | None = None, timeout: float = 180):
    """The script run as a user runs it, from ``cwd``."""
    environ = {k: v for k, v in os.environ.items() if k != cli.DEBUG_ENV}
    return subprocess.run([sys.executable, str(ROOT / script), *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env={**environ, **(env or {})})


def error_line(proc, script: str) -> str:
    """The one error line of a refused run (status lines may come before it; no traceback)."""
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith(f"{os.path.basename(script)}: error: "), line
    return line


# ---------------------------------------------------------------------------------------------
# 1. one-line errors, --debug
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("script", "flags", "expected"), [
    ("baselines/scenario_table.py", ["--runs", "0"], "argument --runs: must be a positive integer, got '0'"),
    ("agents/evaluate.py", ["--scenario", "nosuch"], f"--scenario nosuch: unknown scenario 'nosuch'; {SCENARIO_LIST}"),
    ("baselines/monte_carlo.py", ["--scenario", "nosuch"], f"--scenario nosuch: unknown scenario 'nosuch'; "
                                                           f"{SCENARIO_LIST}"),
    ("agents/train_ppo.py", ["--num-envs", "0", "--out", "run"], "--num-envs: TrainConfig.num_envs must be"),
    ("agents/evaluate.py", ["--policies", "expert", "nosuch"], "--policies nosuch: unknown policy 'nosuch'"),
])
def test_a_bad_value_is_one_line_naming_the_flag(script, flags, expected, tmp_path):
    line = error_line(run(script, *flags, cwd=tmp_path), script)
    assert expected in line
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("how", ["--debug", "env"])
def test_debug_shows_the_traceback(how, tmp_path):
    flags, env = (["--debug"], None) if how == "--debug" else ([], {cli.DEBUG_ENV: "1"})
    proc = run("agents/train_ppo.py", "--num-envs", "0", "--out", "run", *flags, cwd=tmp_path, env=env)
    assert proc.returncode == 1
    assert "Traceback (most recent call last)" in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("ValueError: TrainConfig.num_envs must be")


def test_run_main_keeps_the_traceback_of_a_bug_and_names_a_missing_extra(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["some_script.py"])
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)

    def bug_type():
        return len(3)  # the interpreter's TypeError: a bug

    def bug_key():
        return {}["x"]

    for bug, kind in ((lambda: 1 / 0, ZeroDivisionError), (bug_type, TypeError), (bug_key, KeyError)):
        with pytest.raises(kind):
            cli.run_main(bug)

    def raising(exc):
        def fn():
            raise exc

        return fn

    from quadformation_env.harness.runs import CheckpointError

    for fn, text in ((raising(TypeError("Something.field must be a float")), "Something.field must be a float"),
                     (raising(CheckpointError("run/state.json: truncated")), "run/state.json: truncated"),
                     (raising(ModuleNotFoundError("no plotly", name="plotly")), 'pip install "quadformation_env[viz]"'),
                     (lambda: open("/nonexistent-dir/x"), "/nonexistent-dir/x: No such file or directory")):
        with pytest.raises(SystemExit) as exc:
            cli.run_main(fn)
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("some_script.py: error: ") and text in err, err


def test_interrupt_of_a_training_run_says_how_to_resume(monkeypatch, capsys):
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)

    def interrupted():
        raise KeyboardInterrupt

    for argv, shown in ((["agents/train_ppo.py", "--out", "runs/a b"], "python agents/train_ppo.py --out 'runs/a b' "
                                                                       "--resume"),
                        (["agents/train_ppo.py", "--resume", "--out", "r"], "python agents/train_ppo.py --resume "
                                                                            "--out r")):
        monkeypatch.setattr(sys, "argv", argv)
        with pytest.raises(SystemExit) as exc:
            cli.run_main(interrupted, resume_flag="--resume")
        assert exc.value.code == 130
        assert capsys.readouterr().err == f"interrupted; continue this run with: {shown}\n"
    with pytest.raises(SystemExit) as exc:
        cli.run_main(interrupted)
    assert exc.value.code == 130 and capsys.readouterr().err == "interrupted\n"


def _interrupt_when(script: str, args: list[str], marker: str, cwd: Path):
    """Run ``script``, send SIGINT once its stderr shows ``marker``; (exit status, stderr)."""
    proc = subprocess.Popen([sys.executable, str(ROOT / script), *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, cwd=cwd,
                            env={**os.environ, "PYTHONUNBUFFERED": "1", cli.DEBUG_ENV: "0"})
    seen = []
    try:
        for line in proc.stderr:
            seen.append(line)
            if marker in line:
                time.sleep(0.5)
                proc.send_signal(signal.SIGINT)
                break
        seen.append(proc.stderr.read())
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, "".join(seen)


@pytest.mark.slow  # with Ray installed; in CI's bounds-checked run (fresh numba cache) the SIGINT went unanswered
@pytest.mark.skipif(not HAS_RAY, reason="ray is not installed")
def test_ctrl_c_prints_one_line_and_a_training_script_the_resume_command(tmp_path):
    """Interrupted while waiting for a Ray cluster (a wait in Python, not in a compiled kernel)."""
    args = ["--address", "127.0.0.1:9", "--out", "run"]
    rc, err = _interrupt_when("agents/train_rllib.py", args, "waiting up to", tmp_path)
    assert rc == 130, err
    assert err.strip().splitlines()[-1] == (f"interrupted; continue this run with: python "
                                            f"{ROOT / 'agents/train_rllib.py'} {' '.join(args)} --resume")
    rc, err = _interrupt_when("baselines/monte_carlo.py", ["--ray-address", "127.0.0.1:9", "--out", "mc"],
                              "waiting up to", tmp_path)
    assert rc == 130 and err.strip().splitlines()[-1] == "interrupted", err


# ---------------------------------------------------------------------------------------------
# 2. unwritable outputs refused before any simulation
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("script", "flags"), [
    ("baselines/monte_carlo.py", ["--out", "afile/sub"]),
    ("baselines/run_expert.py", ["--out", "afile/sub"]),
    ("baselines/scenario_table.py", ["--out", "afile/sub"]),
    ("agents/evaluate.py", ["--policies", "expert", "--out", "afile/sub"]),
    ("baselines/run_expert.py", ["--out", "ok", "--video", "afile/run.mp4"]),
    ("baselines/run_expert.py", ["--out", "ok", "--replay", "afile/sub/replay.html"]),
    ("agents/evaluate.py", ["--policies", "expert", "--out", "ok", "--replay", "afile/replay.html"]),
])
def test_an_unwritable_output_is_refused_before_the_run(script, flags, tmp_path):
    (tmp_path / "afile").write_text("a file in the way\n")
    t0 = time.perf_counter()
    line = error_line(run(script, *flags, cwd=tmp_path), script)
    flag = next(f for f in reversed(flags) if f.startswith("--") and "afile" in flags[flags.index(f) + 1])
    assert f"{flag} {flags[flags.index(flag) + 1]}: " in line and "is a file" in line, line
    assert time.perf_counter() - t0 < 60  # no simulation ran (the checks come first)
    assert (tmp_path / "afile").read_text() == "a file in the way\n"
    assert not (tmp_path / "ok").exists()


def test_output_checks_create_nothing_and_refuse_a_folder_as_a_file(tmp_path):
    assert cli.check_output_dir(tmp_path / "new" / "deeper") == str(tmp_path / "new" / "deeper")
    assert cli.check_output_file(tmp_path / "v" / "run.mp4", "--video") == str(tmp_path / "v" / "run.mp4")
    assert sorted(os.listdir(tmp_path)) == []  # the probe files are gone, no folder was made
    with pytest.raises(cli.UsageError, match="--replay .*: it is a folder"):
        cli.check_output_file(tmp_path, "--replay")


# ---------------------------------------------------------------------------------------------
# 3. --video into a new folder; no finite sample to draw
# ---------------------------------------------------------------------------------------------
def test_run_expert_video_into_a_new_folder(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    pytest.importorskip("matplotlib")
    proc = run("baselines/run_expert.py", "--duration", "0.2", "--no-plots", "--out", "out", "--video",
               "new/dir/run.mp4", cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "new" / "dir" / "run.mp4").stat().st_size > 0


def test_writers_refuse_a_rollout_with_no_finite_sample(tmp_path):
    from quadformation_env import make_scenario

    sc = make_scenario("paper")
    t = np.arange(5) * 0.04
    pos = np.full((5, sc.n, 3), np.nan)
    pytest.importorskip("plotly")
    from quadformation_env.harness.replay import write_replay

    with pytest.raises(ValueError, match="no finite sample to draw"):
        write_replay(tmp_path / "r" / "replay.html", sc, t, pos)
    pytest.importorskip("imageio")
    pytest.importorskip("matplotlib")
    from quadformation_env.envs.render import write_video

    with pytest.raises(ValueError, match="no finite sample to draw"):
        write_video(str(tmp_path / "v" / "run.mp4"), sc, t, pos)
    with pytest.raises(ValueError, match="no finite sample to draw"):
        write_video(str(tmp_path / "v" / "run.mp4"), sc, t[:0], pos[:0])
    assert sorted(os.listdir(tmp_path)) == []


# ---------------------------------------------------------------------------------------------
# 4. nothing left to evaluate: the notes say why
# ---------------------------------------------------------------------------------------------
def test_evaluate_says_why_nothing_is_left_to_evaluate(tmp_path):
    line = error_line(run("agents/evaluate.py", "--policies", "residual", "--scenario", "swarm9", "--out", "ev",
                          cwd=tmp_path), "agents/evaluate.py")
    assert "no policies to evaluate: residual: skipped (" in line, line


# ---------------------------------------------------------------------------------------------
# 5. an unreachable Ray cluster is refused within a bounded time
# ---------------------------------------------------------------------------------------------
@pytest.mark.skipif(not HAS_RAY, reason="ray is not installed")
def test_unreachable_ray_address_fails_fast_with_the_address(tmp_path):
    t0 = time.perf_counter()
    proc = run("baselines/monte_carlo.py", "--ray-address", "127.0.0.1:9", "--out", "mc", cwd=tmp_path,
               env={"QUADFORMATION_RAY_TIMEOUT_S": "2"})
    line = error_line(proc, "baselines/monte_carlo.py")
    assert "no Ray cluster answers at 127.0.0.1:9" in line and "gave up after 2 s" in line, line
    assert time.perf_counter() - t0 < 60


@pytest.mark.skipif(not HAS_RAY, reason="ray is not installed")
@pytest.mark.parametrize("bad", [["--address", "127.0.0.1:9"], ["--num-env-runners", "2", "--num-envs", "3"]])
def test_an_rllib_start_refused_for_a_bad_setting_leaves_no_run_folder(tmp_path, bad):
    proc = run("agents/train_rllib.py", *bad, "--out", "run", cwd=tmp_path, env={"QUADFORMATION_RAY_TIMEOUT_S": "2"})
    error_line(proc, "agents/train_rllib.py")
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
@pytest.mark.skipif(not HAS_RAY, reason="ray is not installed")
def test_unreachable_ray_address_gives_up_within_a_minute_by_default(tmp_path):
    t0 = time.perf_counter()
    proc = run("baselines/monte_carlo.py", "--ray-address", "127.0.0.1:9", "--out", "mc", cwd=tmp_path,
               env={"QUADFORMATION_RAY_TIMEOUT_S": ""})
    line = error_line(proc, "baselines/monte_carlo.py")
    assert "no Ray cluster answers at 127.0.0.1:9" in line and "gave up after 30 s" in line, line
    assert time.perf_counter() - t0 < 60


# ---------------------------------------------------------------------------------------------
# --help: every default once, --scenario with its choices
# ---------------------------------------------------------------------------------------------
SCRIPTS = sorted(str(p.relative_to(ROOT)) for d in ("baselines", "agents", "benchmarks")
                 for p in (ROOT / d).glob("*.py") if "argument_parser(" in p.read_text()
                 or "parse_dataclass_args(Args" in p.read_text() or "ArgumentParser(" in p.read_text())


def _help(script: str, monkeypatch, capsys) -> str:
    monkeypatch.syspath_prepend(str((ROOT / script).parent))  # as when run: its folder on the path
    mod = load_script(script, "script_under_test")
    monkeypatch.setattr(sys, "argv", [os.path.basename(script), "--help"])
    with pytest.raises(SystemExit) as exc:
        if hasattr(mod, "Args"):
            cli.parse_dataclass_args(mod.Args, ["--help"])
        else:
            mod.main()
    assert exc.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_help_states_its_default_once(script, monkeypatch, capsys):
    text = _help(script, monkeypatch, capsys)
    entries = [" ".join(e.split()) for e in re.split(r"\n(?=  -)", text.split("options:", 1)[1]) if e.strip()]
    assert any(e.startswith("--debug") for e in entries), "every script takes --debug"
    for e in entries:
        if e.startswith(("-h", "--debug")):
            continue
        assert len(re.findall(r"\(default\b", e)) == 1, e
        # "(None: 20 ms) (default: 0.2)" reads as two defaults: a None meaning only beside a None default
        assert "(None:" not in e or e.endswith("(default: None)"), e
    if "--scenario NAME" in text:
        assert "choices: paper, tetrahedron, k5" in " ".join(text.split())


def test_agent_dt_help_of_the_residual_script(monkeypatch, capsys):
    text = " ".join(_help("agents/train_residual_ppo.py", monkeypatch, capsys).split())
    assert "--agent-dt AGENT_DT agent step in s, or None for 20 ms (default: 0.2)" in text
    assert "(default: formation_scale=0.002)" in text
