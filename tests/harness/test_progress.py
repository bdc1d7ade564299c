"""Feedback on long work: the compile notice of a cold kernel cache, and the scripts' progress on
stderr (first line within seconds, bars over simulated time, a closing line naming the outputs)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

import quadformation_env as qf
from quadformation_env import _kernel_cache

ROOT = Path(__file__).resolve().parents[2]
FIRST_LINE_S = 15.0
"""The first stderr line must come this soon (interpreter start and imports on a busy 2-core machine)."""


def _kernel(index: dict):
    return SimpleNamespace(_cache=SimpleNamespace(_cache_file=SimpleNamespace(_load_index=lambda: index)))


def test_compile_notice_only_when_the_kernels_are_not_cached(monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(_kernel_cache, "_noticed", False)
    assert _kernel_cache.compile_with_notice([_kernel({"sig": 1})], lambda: calls.append(1)) is None
    assert capsys.readouterr().err == "" and calls == []  # cached: silent, nothing compiled
    monkeypatch.setattr(_kernel_cache, "_noticed", False)
    assert _kernel_cache.compile_with_notice([_kernel({"sig": 1}), _kernel({})], lambda: calls.append(1)) >= 0.0
    err = capsys.readouterr().err.splitlines()
    assert err[0] == _kernel_cache.COMPILE_NOTICE and err[1].startswith("quadformation_env: kernels compiled in")
    assert calls == [1]
    assert _kernel_cache.compile_with_notice([_kernel({})], lambda: calls.append(1)) is None  # once per process
    assert _kernel_cache.is_cached([object()])  # cannot tell (no numba cache): say nothing


def test_the_package_kernels_are_cached_after_a_step():
    from quadformation_env.control.expert import expert_batch
    from quadformation_env.envs.fused import advance

    env = qf.parallel_env("paper", max_steps=1)
    obs, _ = env.reset(seed=0)
    env.step(qf.ExpertPolicy(env)(obs))
    assert _kernel_cache.is_cached([advance, expert_batch])


def run_script(args: list[str], cwd) -> tuple[subprocess.CompletedProcess, float]:
    """Run a script; returns the finished process and the seconds until its first stderr bytes."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first, chunks = [], []

    def read():
        while chunk := proc.stderr.read1(4096):
            first.append(first[0] if first else time.perf_counter() - t0)
            chunks.append(chunk)

    reader = threading.Thread(target=read)
    reader.start()
    out = proc.stdout.read()
    proc.wait(timeout=300)
    reader.join()
    done = subprocess.CompletedProcess(proc.args, proc.returncode, out.decode(), b"".join(chunks).decode())
    return done, first[0] if first else float("inf")


SCRIPTS = {
    "run_expert": (["baselines/run_expert.py", "--duration", "1", "--no-plots", "--out", "{out}",
                    "--video", "{out}/run.mp4", "--replay", "{out}/replay.html"], "| settle_time_s |"),
    "monte_carlo": (["baselines/monte_carlo.py", "--runs", "2", "--duration", "0.2", "--no-plots", "--out", "{out}"],
                    "| success_rate |"),
    "scenario_table": (["baselines/scenario_table.py", "--scenarios", "paper", "--runs", "1", "--duration", "0.2",
                        "--out", "{out}"], "| `paper` | 3 |"),  # its bar counts scenarios
    "evaluate": (["agents/evaluate.py", "--policies", "expert", "hover", "--episodes", "2", "--duration", "1",
                  "--no-figures", "--out", "{out}", "--video-policy", "hover", "--replay", "{out}/hover.html"],
                 "| hover |"),
}


@pytest.mark.parametrize("name", list(SCRIPTS))
def test_scripts_report_progress_on_stderr(name, tmp_path):
    args, table = SCRIPTS[name]
    out = str(tmp_path / "out")
    proc, first = run_script([str(ROOT / a) if a.endswith(".py") else a.format(out=out) for a in args], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert first < FIRST_LINE_S, f"first progress line after {first:.1f} s"
    err = proc.stderr.replace("\r", "\n")
    assert ("scenario/s" if name == "scenario_table" else "sim s/s") in err  # a bar with its rate
    assert err.rstrip().splitlines()[-1] == f"done: outputs in {out}"
    assert table in proc.stdout and "sim s" not in proc.stdout  # stdout keeps only the tables and paths
    if name == "run_expert":
        import imageio.v2 as imageio

        assert imageio.get_reader(os.path.join(out, "run.mp4")).count_frames() == 25  # 0 ... 0.96 s at 25 fps
        assert os.path.getsize(os.path.join(out, "replay.html")) > 1e6
    if name == "evaluate":
        assert os.path.getsize(os.path.join(out, "hover.html")) > 1e6


@pytest.mark.slow
def test_a_cold_cache_is_announced_before_it_compiles(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba_cache"))
    code = "import quadformation_env as q; q.parallel_env('paper')"
    cold = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=1200)
    lines = cold.stderr.splitlines()
    assert lines[0] == _kernel_cache.COMPILE_NOTICE and lines[1].startswith("quadformation_env: kernels compiled in")
    warm = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert warm.stderr == ""
