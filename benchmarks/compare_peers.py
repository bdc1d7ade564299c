"""Throughput against peer batched quadrotor / multi-agent simulators, in one run.

    python benchmarks/compare_peers.py [--quick] [--peer-python NAME=PY ...] [--out benchmarks/results]

What it measures
----------------
Vehicle-physics-steps per second (physics steps x vehicles / wall s), each system with its own
controller in the loop, warm-up (numba cache load, JIT, XLA compile) excluded, every workload
timed for a fixed wall budget (3 s, 0.5 s with ``--quick``):

* this project: ``FormationSim(make_scenario("paper"), B, action_mode="residual")`` with zero
  residuals, i.e. the hosted expert (backstepping controller) at 500 Hz and RK4 at 1 ms
  (``samples_per_step`` = 10 control samples x ``substeps`` = 2 RK4 steps per 20 ms agent step);
  vehicle-physics-steps per ``step`` = B x 3 x 10 x 2. Headline B = 1366 (4098 vehicles), plus the
  vehicle counts that match each peer (B = 334, 1024, 3334). Swarms that terminate keep being
  stepped, which is fine for throughput. float64.
* RotorPy (``rotorpy[batched]``): ``BatchedMultirotor`` (crazyflie params, aero on,
  ``cmd_motor_speeds``, ``integrator="rk4"`` = one torchdiffeq fixed-grid RK4 step per call,
  t_step 10 ms) with ``BatchedSE3Control`` every step, hovering at the origin from random starts,
  for 1000 and 4098 vehicles. The loop is ``controller.update`` + ``vehicle.step`` only (no IMU,
  trajectory object, safety checks or history stacking that ``simulate_batch`` adds), which
  favours RotorPy. float64.
* VMAS: ``vmas.make_env(scenario, num_envs=1024)`` stepped with uniform random continuous actions
  (``env.get_random_actions()``; a pool of 8 is drawn before the timing and cycled, so action
  sampling is not timed): ``navigation`` (4 agents, lidar, 2 physics substeps per env step) and
  ``mpe/simple_spread`` (3 agents, 1 substep). Counted as agents x env steps (point masses,
  semi-implicit Euler at dt 0.1 s); the JSON also gives agents x physics substeps. float32.
* crazyflow: ``Sim(n_worlds=1000, n_drones=10, control="state")`` (first-principles dynamics,
  500 Hz, the onboard Mellinger state controller at 100 Hz and its attitude loop at 500 Hz),
  5 physics steps per ``state_control`` + ``step(5)`` call, ``jax.block_until_ready`` on every
  call; default integrator (Euler) and ``integrator="rk4"``. float32.

The ratio column is this project's headline figure (B = 1366) over the peer's; the like-for-like
ratio uses this project at the vehicle count closest to the peer's (ceil(vehicles / 3) swarms).

Fairness: everything runs on one core. The parent pins itself (``os.sched_setaffinity``) to one
CPU (``--cpu``, default the highest one allowed; ``--no-pin`` turns this off) and the peer
workers inherit it; ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``, ``OPENBLAS_NUM_THREADS`` and
``NUMBA_NUM_THREADS`` are 1, torch gets ``set_num_threads(1)`` / ``set_num_interop_threads(1)``
and XLA ``--xla_cpu_multi_thread_eigen=false`` with ``JAX_PLATFORMS=cpu`` (without that flag the
crazyflow loop used ~1.4 cores here; with it, or with the affinity mask alone, 1.0). The JSON
records process CPU time / wall time of every timed loop so a reader can check. This project runs
with its default ``threads=1`` (the serial kernels).

Peers are never installed by this script. Each peer runs in a subprocess (``PY compare_peers.py
--worker NAME --seconds S``, which prints one JSON line): with the interpreter given by
``--peer-python NAME=PY``, otherwise with this interpreter if the peer is importable here,
otherwise it is reported as "not importable".

Setting up the peer environments (what was used; each peer in its own venv, Python 3.11)
------------------------------------------------------------------------------------------
    python3.11 -m venv /tmp/peers/rotorpy
    /tmp/peers/rotorpy/bin/pip install --upgrade pip
    /tmp/peers/rotorpy/bin/pip install torch==2.13.0        # CPU wheel first
    /tmp/peers/rotorpy/bin/pip install "rotorpy[batched]"    # rotorpy 3.0.0 + torchdiffeq, roma, opt-einsum

    python3.11 -m venv /tmp/peers/vmas
    /tmp/peers/vmas/bin/pip install --upgrade pip
    /tmp/peers/vmas/bin/pip install torch==2.13.0
    /tmp/peers/vmas/bin/pip install vmas                     # vmas 1.5.2

    python3.11 -m venv /tmp/peers/crazyflow
    /tmp/peers/crazyflow/bin/pip install --upgrade pip
    /tmp/peers/crazyflow/bin/pip install crazyflow           # crazyflow 0.4.0, jax 0.10.1, mujoco-mjx

Running it
----------
    python benchmarks/compare_peers.py \\
        --peer-python rotorpy=/tmp/peers/rotorpy/bin/python \\
        --peer-python vmas=/tmp/peers/vmas/bin/python \\
        --peer-python crazyflow=/tmp/peers/crazyflow/bin/python

Prints a markdown table and writes ``compare_peers.md`` and ``compare_peers.json`` into ``--out``.
The figures depend on the machine and on whatever else is running on it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from importlib import metadata, util

THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false",
    "JAX_PLATFORMS": "cpu",
}

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _shown_path(path: str) -> str:
    """``path`` as recorded in the results: relative to the repository when inside it, else only its
    last two components, so that committed results name no directory of the machine they ran on."""
    path = os.path.abspath(path)
    if os.path.commonpath([path, REPO_ROOT]) == REPO_ROOT:
        return os.path.relpath(path, REPO_ROOT)
    return os.path.join("<outside the repository>", *path.split(os.sep)[-2:])


PEERS = {  # name -> importable module, distributions whose versions are recorded
    "rotorpy": ("rotorpy", ("rotorpy", "torch", "torchdiffeq", "roma", "numpy")),
    "vmas": ("vmas", ("vmas", "torch", "numpy")),
    "crazyflow": ("crazyflow", ("crazyflow", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy")),
}

HEADLINE_B = 1366  # 4098 vehicles
N_VEHICLES = 3  # the paper scenario
ROTORPY_COUNTS = (1000, 4098)
VMAS_ENVS = 1024
VMAS_SCENARIOS = (("navigation", 4), ("simple_spread", 3))  # (scenario, default agent count)
CF_WORLDS, CF_DRONES = 1000, 10
WORKER_TIMEOUT_S = 900


def _apply_thread_env() -> None:
    for k, v in THREAD_ENV.items():
        os.environ.setdefault(k, v)


def _pin(cpu: int | None) -> list[int] | None:
    """Pin this process (and its future children) to one CPU; return the resulting mask."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    return sorted(os.sched_getaffinity(0))


def _versions(dists) -> dict[str, str | None]:
    out = {}
    for d in dists:
        try:
            out[d] = metadata.version(d)
        except metadata.PackageNotFoundError:
            out[d] = None
    return out


def _time_loop(fn, seconds: float) -> dict:
    """Call ``fn`` until ``seconds`` of wall time have passed (warm-up is the caller's job)."""
    calls = 0
    c0, t0 = time.process_time(), time.perf_counter()
    while True:
        fn()
        calls += 1
        el = time.perf_counter() - t0
        if el >= seconds:
            break
    return {"calls": calls, "elapsed_s": el, "cpu_per_wall": (time.process_time() - c0) / el}


def _warm(fn, n: int = 2) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return time.perf_counter() - t0


# --------------------------------------------------------------------------------------------
# this project

def bench_ours(b: int, seconds: float) -> dict:
    import numpy as np

    import quadformation_env as qf
    from quadformation_env.envs import FormationSim

    sc = qf.make_scenario("paper")
    core = FormationSim(sc, b, action_mode="residual")
    core.reset([np.random.default_rng(k) for k in range(b)])
    act = np.zeros((b, sc.n, 4))
    warm = _warm(lambda: core.step(act))
    per_call = b * sc.n * core.samples_per_step * sc.substeps
    r = _time_loop(lambda: core.step(act), seconds)
    return {
        "system": "quadformation_env",
        "workload": f"paper, expert 500 Hz + RK4 1 ms (residual mode), B={b} x N={sc.n}",
        "vehicles": b * sc.n,
        "params": {"scenario": "paper", "B": b, "N": sc.n, "action_mode": "residual", "actions": "zeros",
                   "sim_dt": sc.sim_dt, "control_dt": sc.control_dt, "substeps": sc.substeps,
                   "samples_per_step": core.samples_per_step, "agent_dt": core.agent_dt,
                   "integrator": "rk4", "dtype": "float64",
                   "physics_steps_per_call": core.samples_per_step * sc.substeps},
        "vps": r["calls"] * per_call / r["elapsed_s"],
        "warmup_s": warm,
        **r,
    }


# --------------------------------------------------------------------------------------------
# peer workers (run inside the peer's interpreter; import only the peer and its dependencies)

def _torch_single_thread():
    import torch

    torch.set_num_threads(1)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # already set / parallel work started
        pass
    return torch


def worker_rotorpy(seconds: float) -> list[dict]:
    torch = _torch_single_thread()
    import numpy as np
    from rotorpy.controllers.quadrotor_control import BatchedSE3Control
    from rotorpy.vehicles.crazyflie_params import quad_params
    from rotorpy.vehicles.multirotor import BatchedMultirotor, BatchedMultirotorParams

    dev = torch.device("cpu")
    dt = 0.01
    rows = []
    for m in ROTORPY_COUNTS:
        params = BatchedMultirotorParams([quad_params] * m, m, dev)
        hover = math.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))
        gen = torch.Generator().manual_seed(0)
        d = dict(dtype=torch.double, device=dev)
        x0 = {"x": (torch.rand(m, 3, generator=gen, **d) - 0.5) * 2.0,
              "v": torch.zeros(m, 3, **d),
              "q": torch.tensor([0.0, 0.0, 0.0, 1.0], **d).repeat(m, 1),
              "w": torch.zeros(m, 3, **d),
              "wind": torch.zeros(m, 3, **d),
              "rotor_speeds": torch.full((m, 4), hover, **d)}
        veh = BatchedMultirotor(params, m, x0, dev, control_abstraction="cmd_motor_speeds", aero=True,
                                integrator="rk4")
        ctl = BatchedSE3Control(params, m, dev)
        z = torch.zeros(m, 3, **d)
        flat = {"x": z.clone(), "x_dot": z.clone(), "x_ddot": z.clone(), "x_dddot": z.clone(),
                "x_ddddot": z.clone(), "yaw": torch.zeros(m, **d), "yaw_dot": torch.zeros(m, **d)}
        idxs = np.arange(m)  # what simulate_batch passes (running_idxs)
        sim = {"state": {k: v.clone() for k, v in x0.items()}, "t": 0.0}

        def step(sim=sim, veh=veh, ctl=ctl, flat=flat, idxs=idxs):
            control = ctl.update(sim["t"], sim["state"], flat, idxs=idxs)
            sim["state"] = veh.step(sim["state"], control, dt, idxs=idxs)
            sim["t"] += dt

        warm = _warm(step, 3)
        r = _time_loop(step, seconds)
        err = float(sim["state"]["x"].abs().max())
        rows.append({
            "system": "RotorPy",
            "workload": f"BatchedMultirotor RK4 + BatchedSE3Control, {m} vehicles",
            "vehicles": m,
            "params": {"vehicles": m, "quad_params": "crazyflie", "integrator": "rk4 (torchdiffeq, 1 step/call)",
                       "t_step": dt, "aero": True, "control_abstraction": "cmd_motor_speeds",
                       "controller": "BatchedSE3Control every physics step", "task": "hover at origin",
                       "initial_x": "uniform [-1, 1]^3", "dtype": "float64", "device": "cpu",
                       "max_abs_x_at_end": err},
            "vps": r["calls"] * m / r["elapsed_s"],
            "warmup_s": warm,
            **r,
        })
    return rows


def worker_vmas(seconds: float) -> list[dict]:
    _torch_single_thread()
    import vmas

    rows = []
    for scen, _ in VMAS_SCENARIOS:
        env = vmas.make_env(scen, num_envs=VMAS_ENVS, device="cpu", continuous_actions=True, seed=0)
        env.reset()
        pool = [env.get_random_actions() for _ in range(8)]
        k = {"i": 0}

        def step(env=env, pool=pool, k=k):
            env.step(pool[k["i"] % len(pool)])
            k["i"] += 1

        warm = _warm(step, 3)
        r = _time_loop(step, seconds)
        n_agents = env.n_agents
        substeps = env.world._substeps
        rows.append({
            "system": "VMAS",
            "workload": f"{scen}, {VMAS_ENVS} envs x {n_agents} agents, random actions (agents x env steps)",
            "vehicles": VMAS_ENVS * n_agents,
            "params": {"scenario": scen, "num_envs": VMAS_ENVS, "n_agents": n_agents, "env_dt": env.world.dt,
                       "physics_substeps": substeps, "actions": "uniform random, pool of 8 pre-drawn",
                       "counted": "agents x env steps", "dtype": "float32", "device": "cpu"},
            "vps": r["calls"] * VMAS_ENVS * n_agents / r["elapsed_s"],
            "vps_incl_substeps": r["calls"] * VMAS_ENVS * n_agents * substeps / r["elapsed_s"],
            "warmup_s": warm,
            **r,
        })
    return rows


def worker_crazyflow(seconds: float) -> list[dict]:
    import warnings

    import jax
    import numpy as np
    from crazyflow.control import Control
    from crazyflow.sim import Sim
    from crazyflow.sim.integration import Integrator

    rows = []
    for integ in (Integrator.default, Integrator.rk4):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            sim = Sim(n_worlds=CF_WORLDS, n_drones=CF_DRONES, control=Control.state, integrator=integ,
                      device="cpu")
            build = time.perf_counter() - t0
        sim.reset()
        cmd = np.zeros((CF_WORLDS, CF_DRONES, 16), np.float32)
        cmd[..., :3] = np.asarray(sim.data.states.pos) + np.array([0.0, 0.0, 0.5], np.float32)
        cmd[..., 12] = 1.0  # quaternion xyzw, identity
        n_steps = sim.freq // sim.control_freq

        def step(sim=sim, cmd=cmd, n_steps=n_steps):
            sim.state_control(cmd)
            sim.step(n_steps)
            jax.block_until_ready(sim.data)

        warm = _warm(step, 3)
        r = _time_loop(step, seconds)
        nv = CF_WORLDS * CF_DRONES
        rows.append({
            "system": "crazyflow",
            "workload": f"state control, {CF_DRONES} drones x {CF_WORLDS} worlds, {str(sim.integrator)} "
                        f"{sim.freq} Hz",
            "vehicles": nv,
            "params": {"n_worlds": CF_WORLDS, "n_drones": CF_DRONES, "control": "state",
                       "state_ctrl_hz": sim.control_freq, "physics_hz": sim.freq, "dynamics": str(sim.dynamics),
                       "integrator": str(sim.integrator), "physics_steps_per_call": n_steps,
                       "task": "hover 0.5 m above the reset position", "sync": "block_until_ready every call",
                       "dtype": "float32", "device": str(sim.device), "build_s": build},
            "vps": r["calls"] * n_steps * nv / r["elapsed_s"],
            "warmup_s": warm,
            **r,
        })
    return rows


WORKERS = {"rotorpy": worker_rotorpy, "vmas": worker_vmas, "crazyflow": worker_crazyflow}


def run_worker(name: str, seconds: float, cpu: int | None) -> None:
    _apply_thread_env()
    mask = _pin(cpu)
    out = {"peer": name, "python": sys.executable, "python_version": platform.python_version(),
           "versions": _versions(PEERS[name][1]), "affinity": mask,
           "thread_env": {k: os.environ.get(k) for k in THREAD_ENV}}
    try:
        out["rows"] = WORKERS[name](seconds)
        out["status"] = "ok"
    except ImportError as e:
        out["status"] = "not importable"
        out["error"] = f"{type(e).__name__}: {e}"
    except Exception as e:  # report, do not crash the comparison
        out["status"] = "failed"
        out["error"] = f"{type(e).__name__}: {e}"
    if name in ("rotorpy", "vmas") and out["status"] == "ok":
        import torch

        out["torch_threads"] = {"intra": torch.get_num_threads(), "interop": torch.get_num_interop_threads()}
    sys.stdout.flush()
    print(json.dumps(out), flush=True)


def call_worker(name: str, python: str, seconds: float, cpu: int | None) -> dict:
    cmd = [python, os.path.abspath(__file__), "--worker", name, "--seconds", str(seconds)]
    if cpu is not None:
        cmd += ["--cpu", str(cpu)]
    env = dict(os.environ)
    env.update({k: env.get(k, v) for k, v in THREAD_ENV.items()})
    env.pop("PYTHONPATH", None)  # the peer's own environment only
    t0 = time.perf_counter()
    cwd = tempfile.mkdtemp(prefix=f"compare_peers_{name}_")  # peers may drop files (MuJoCo writes MUJOCO_LOG.TXT)
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=WORKER_TIMEOUT_S,
                           stdin=subprocess.DEVNULL, cwd=cwd)
    except (FileNotFoundError, PermissionError) as e:
        return {"peer": name, "python": python, "status": "not importable", "error": str(e)}
    except subprocess.TimeoutExpired:
        return {"peer": name, "python": python, "status": "failed", "error": f"timeout after {WORKER_TIMEOUT_S} s"}
    finally:
        shutil.rmtree(cwd, ignore_errors=True)
    for line in reversed(p.stdout.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                res = json.loads(line)
            except json.JSONDecodeError:
                continue
            if res.get("peer") == name:
                res["worker_wall_s"] = time.perf_counter() - t0
                return res
    tail = (p.stderr or p.stdout).strip().splitlines()[-3:]
    return {"peer": name, "python": python, "status": "failed", "error": f"rc={p.returncode}: " + " | ".join(tail)}


# --------------------------------------------------------------------------------------------
# driver

def _fmt(x: float | None) -> str:
    return "—" if x is None else f"{x:.3g}"


def main(argv=None) -> None:
    try:  # each default once in --help; a peer's interpreter (--worker) may not have this package
        from quadformation_env.harness.cli import HelpFormatter as formatter
    except ImportError:
        formatter = argparse.HelpFormatter
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0], formatter_class=formatter)
    ap.add_argument("--quick", action="store_true", help="0.5 s per workload instead of 3 s (smoke test)")
    ap.add_argument("--peer-python", action="append", default=[], metavar="NAME=PY",
                    help=f"interpreter for a peer ({', '.join(PEERS)}); repeatable")
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--seconds", type=float, default=None, help="timing budget per workload (overrides --quick)")
    ap.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the highest one allowed)")
    ap.add_argument("--no-pin", action="store_true", help="do not pin to one CPU")
    ap.add_argument("--worker", choices=sorted(WORKERS), help=argparse.SUPPRESS)
    ap.add_argument("--debug", action="store_true",
                    help="show the full traceback of an error instead of one line (also: QUADFORMATION_DEBUG=1)")
    args = ap.parse_args(argv)
    seconds = args.seconds if args.seconds is not None else (0.5 if args.quick else 3.0)

    if args.worker:
        run_worker(args.worker, seconds, args.cpu)
        return

    peer_py = {}
    for item in args.peer_python:
        name, sep, py = item.partition("=")
        if not sep or name not in PEERS:
            ap.error(f"--peer-python wants NAME=PY with NAME in {sorted(PEERS)}, got {item!r}")
        peer_py[name] = os.path.abspath(py) if os.sep in py else (shutil.which(py) or py)

    _apply_thread_env()
    cpu = None
    if not args.no_pin and hasattr(os, "sched_getaffinity"):
        cpu = args.cpu if args.cpu is not None else max(os.sched_getaffinity(0))
    mask = _pin(cpu)
    load_before = os.getloadavg() if hasattr(os, "getloadavg") else None

    # this project, at the headline size and at each peer's vehicle count
    counts = list(ROTORPY_COUNTS) + [VMAS_ENVS * n for _, n in VMAS_SCENARIOS] + [CF_WORLDS * CF_DRONES]
    sizes = [HEADLINE_B] + sorted({math.ceil(c / N_VEHICLES) for c in counts} - {HEADLINE_B})
    ours = {}
    for b in sizes:
        ours[b] = bench_ours(b, seconds)
        print(f"# quadformation_env B={b}: {ours[b]['vps']:.3g} vehicle-physics-steps/s", file=sys.stderr)

    peers = {}
    for name, (module, _) in PEERS.items():
        py = peer_py.get(name)
        if py is None:
            if util.find_spec(module) is None:
                peers[name] = {"peer": name, "python": None, "status": "not importable",
                               "error": f"no --peer-python {name}=PY and {module} is not importable here"}
                print(f"# {name}: not importable", file=sys.stderr)
                continue
            py = sys.executable
        peers[name] = call_worker(name, py, seconds, cpu)
        print(f"# {name}: {peers[name]['status']} {peers[name].get('error', '')}", file=sys.stderr)
        for r in peers[name].get("rows", []):
            b = math.ceil(r["vehicles"] / N_VEHICLES)
            if b not in ours:
                ours[b] = bench_ours(b, seconds)

    headline_end = bench_ours(HEADLINE_B, seconds)  # drift check: was the machine equally busy?
    load_after = os.getloadavg() if hasattr(os, "getloadavg") else None
    head = ours[HEADLINE_B]["vps"]
    try:
        our_version = metadata.version("quadformation_env")
    except metadata.PackageNotFoundError:
        our_version = "?"
    import quadformation_env

    pkg_dir = os.path.dirname(os.path.abspath(quadformation_env.__file__))
    rev = dirty = None
    try:
        git = ["git", "-C", pkg_dir]
        rev = subprocess.run(git + ["rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             timeout=10).stdout.strip() or None
        if rev:
            dirty = bool(subprocess.run(git + ["status", "--porcelain", "--", "."], capture_output=True, text=True,
                                        timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass

    lines = [
        "| system | version | workload | vehicle-physics-steps/s | ratio (this project B=1366 / peer) "
        "| like-for-like ratio (this project at matched count / peer) |",
        "|---|---|---|---|---|---|",
    ]
    for b in sorted(ours):
        r = ours[b]
        lines.append(f"| quadformation_env | {our_version} | {r['workload']} | {_fmt(r['vps'])} | — | — |")
    table_rows = []
    for name, res in peers.items():
        ver = (res.get("versions") or {}).get(PEERS[name][1][0]) or "—"
        if res.get("status") != "ok":
            lines.append(f"| {name} | {ver} | {res['status']}: {res.get('error', '')} | — | — | — |")
            continue
        for r in res["rows"]:
            b = math.ceil(r["vehicles"] / N_VEHICLES)
            r["ratio_headline"] = head / r["vps"]
            r["like_for_like_B"] = b
            r["ratio_like_for_like"] = ours[b]["vps"] / r["vps"]
            table_rows.append(r)
            lines.append(f"| {r['system']} | {ver} | {r['workload']} | {_fmt(r['vps'])} | "
                         f"{r['ratio_headline']:.3g} | {r['ratio_like_for_like']:.3g} (vs B={b} x {N_VEHICLES}) |")
    lines += [
        "",
        f"One core: pinned to CPU {mask if cpu is not None else '(not pinned)'}, OMP/MKL/OPENBLAS/NUMBA threads 1, "
        "torch 1 intra-op / 1 inter-op thread, XLA multi-thread Eigen off. "
        f"{seconds:g} s per workload after warm-up. quadformation_env from {_shown_path(pkg_dir)} at {rev or '?'}"
        f"{' + uncommitted changes' if dirty else ''}; B={HEADLINE_B} re-measured at the end: "
        f"{_fmt(headline_end['vps'])} ({headline_end['vps'] / head - 1:+.0%}). Load average before/after: "
        f"{load_before and [round(x, 2) for x in load_before]} / {load_after and [round(x, 2) for x in load_after]}.",
    ]
    md = "\n".join(lines)
    print(md)

    res = {
        "machine": {"processor": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
                    "platform": platform.platform(), "python": platform.python_version(),
                    "python_executable": _shown_path(sys.executable)},
        "pinning": {"cpu": cpu, "affinity": mask, "thread_env": {k: os.environ.get(k) for k in THREAD_ENV},
                    "torch": "set_num_threads(1), set_num_interop_threads(1)",
                    "jax": "XLA_FLAGS --xla_cpu_multi_thread_eigen=false, JAX_PLATFORMS=cpu; one core via affinity"},
        "seconds_per_workload": seconds,
        "load_average_before": load_before,
        "load_average_after": load_after,
        "quadformation_env": {"version": our_version, "git_rev": rev, "package_dir": _shown_path(pkg_dir),
                              "uncommitted_changes_in_package": dirty, "headline_B": HEADLINE_B,
                              "rows": [ours[b] for b in sorted(ours)], "headline_rerun_at_end": headline_end},
        "peers": peers,
        "peer_versions": {n: p.get("versions") for n, p in peers.items()},
        "note": "provisional: figures depend on the machine and on concurrent load",
    }
    from quadformation_env.harness.runs import atomic_write, write_json  # the parent only: workers run in peer venvs

    atomic_write(os.path.join(args.out, "compare_peers.md"), lambda fh: fh.write(md + "\n"))
    write_json(res, os.path.join(args.out, "compare_peers.json"))


if __name__ == "__main__":
    if "--worker" in sys.argv:  # a peer's interpreter, which may not have this package
        main()
    else:
        from quadformation_env.harness.cli import run_main

        run_main(main)
