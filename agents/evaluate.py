"""Compare policies on held-out seeds under the same constraints: table, CSV/JSON and figures.

    python agents/evaluate.py --policies expert expert_retuned residual ppo hover random gradient \\
        --episodes 50 --scenario paper --model runs/residual_paper_s0/best --ppo-model runs/ppo_paper_s0/best \\
        --out results/paper
    # three training seeds: one row each plus a pooled row, and their learning curves
    python agents/evaluate.py --policies expert expert_retuned residual --model runs/res_s{0,1,2}/best \\
        --learning-curves runs/res_s0 runs/res_s1 runs/res_s2 --out results/paper

Policies (``--policies``): ``expert`` (the paper's expert, wrench mode, 2 ms), ``expert_retuned``
(the expert with its interception gain ``k_T`` chosen by a grid search on the *selection* seeds,
:func:`quadformation_env.harness.rl_eval.retune_interception_gain`; ``--retuned-k-t`` skips the search),
``residual`` (alias ``residual_ppo``: every ``--model`` folder), ``ppo`` (every ``--ppo-model``
folder), ``hover``, ``random``, ``gradient`` (the classical baseline), ``velocity_law`` (a
memoryless proportional law in the learners' ``velocity`` mode,
``control.classical.VelocityFormationPolicy``). A pure PPO policy whose model folder is not
given is skipped with a note; ``residual`` without ``--model`` flies the
shipped checkpoint :data:`SHIPPED_RESIDUAL`
(``agents/checkpoints/residual_velocity_randomized_mismatch``, the ``residual_velocity`` policy
of the training recipe, trained over randomised mismatch), so the script works right after
install. ``ippo``, ``mappo`` and ``ppo_lagrangian`` fly the run folders of ``agents/train_marl.py``
given by ``--ippo-model``, ``--mappo-model`` and ``--ppo-lagrangian-model`` (without one, the
checkpoint ``agents/checkpoints/<algo>_paper`` where one is shipped; else skipped with a note).
``--safety-off`` adds, for every residual model, a row flown with the safety layer
disabled (``SafetyLayer(enabled=False)``; same model, same seeds), label suffix ``[safety off]``.

Episodes run on held-out seeds ``--seed-base, --seed-base + 1, ...`` (default 100000...),
disjoint from the selection seeds the checkpoints and the re-tuned gain were chosen on. The
logic is :mod:`quadformation_env.harness.rl_eval`; outputs in ``--out``: ``results.md``,
``results.csv``, ``episodes.csv``, ``results.json``, ``series.npz``, ``retune.json``,
``bars.png``, ``trajectories.png`` and (``--learning-curves``) ``learning_curves.png``;
``--video PATH.mp4`` adds an MP4 (real time, 25 fps) and ``--replay PATH.html`` an interactive
3D replay (:mod:`quadformation_env.harness.replay`) of the first held-out seed of ``--video-policy``
(default: the first policy evaluated). Progress (a bar per policy in simulated seconds) goes to
stderr, the table to stdout.

``--ray-address`` (``local`` starts Ray here, ``auto`` joins the running cluster) splits every
policy's held-out seeds over Ray tasks (:func:`quadformation_env.harness.distributed.evaluate`,
``--chunks`` per policy, default one per CPU); the per-episode results are those of the
single-process run. ``--model`` also takes the ``best/`` or ``final/`` of an RLlib run
(``agents/train_rllib.py`` exports them in the same form).
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from dataclasses import dataclass

from quadformation_env.control.hosted import scenario_gains
from quadformation_env.control.safety import SafetyLayer
from quadformation_env.envs.modes import RESIDUAL_MODES
from quadformation_env.harness import rl_eval
from quadformation_env.harness.cli import (
    UsageError,
    check_output_dir,
    check_output_file,
    parse_dataclass_args,
    run_main,
)
from quadformation_env.harness.policies import (
    EVALUATE_POLICIES,
    MARL_POLICIES,
    SHIPPED_CHECKPOINTS,
    expert_spec,
    gradient_spec,
    hover_spec,
    random_spec,
    sb3_spec,
    velocity_law_spec,
)
from quadformation_env.harness.progress import SimTimeBar, status
from quadformation_env.harness.runs import legacy_model, read_run_config, verify_model_folder, write_json
from quadformation_env.scenarios import make_scenario

ALL_POLICIES = EVALUATE_POLICIES
MIN_REPORT_EPISODES = 32
CHECKPOINTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "checkpoints")
SHIPPED_RESIDUAL = os.path.join(CHECKPOINTS, SHIPPED_CHECKPOINTS["residual"])
"""The shipped residual checkpoint: the ``residual`` policy's model when no ``--model`` is given."""


@dataclass
class Args:
    """Evaluate policies on held-out seeds of a scenario."""

    policies: tuple[str, ...] = ALL_POLICIES + MARL_POLICIES
    """policies to compare: expert expert_retuned residual (residual_ppo) ppo hover random gradient velocity_law
    ippo mappo ppo_lagrangian"""
    episodes: int = 50
    """held-out episodes (seeds) per policy; at least 32 for a reportable result"""
    scenario: str = "paper"
    """registered scenario name"""
    duration: float | None = None
    """episode length in s (None: the scenario's)"""
    model: tuple[str, ...] = ()
    """residual PPO model folders (a run, its best/ or a checkpoint); several: one row each plus a pooled row;
    none: the shipped checkpoint agents/checkpoints/residual_velocity_randomized_mismatch"""
    safety_off: bool = False
    """also fly every residual model with the safety layer disabled (extra rows, label suffix [safety off])"""
    ppo_model: tuple[str, ...] = ()
    """pure PPO model folders"""
    ippo_model: tuple[str, ...] = ()
    """IPPO run folders (agents/train_marl.py --algo ippo); none: agents/checkpoints/ippo_paper if shipped"""
    mappo_model: tuple[str, ...] = ()
    """MAPPO run folders (--algo mappo); none: agents/checkpoints/mappo_paper if shipped"""
    ppo_lagrangian_model: tuple[str, ...] = ()
    """PPO-Lagrangian run folders (--algo ppo_lagrangian); none: agents/checkpoints/ppo_lagrangian_paper if shipped"""
    out: str = "results/eval"
    """output folder"""
    seed_base: int = rl_eval.HELD_OUT_BASE
    """first held-out seed"""
    retuned_k_t: float | None = None
    """use this k_T for expert_retuned instead of the grid search on the selection seeds"""
    retune_grid: tuple[float, ...] = rl_eval.RETUNE_GRID
    """k_T values of the grid search (1/s)"""
    learning_curves: tuple[str, ...] = ()
    """training run folders whose progress.csv to plot (mean +- std over them)"""
    figures: bool = True
    """write the figures (needs matplotlib)"""
    torch_threads: int | None = 1
    """torch.set_num_threads for the learned policies' inference, or None for torch's default"""
    video: str | None = None
    """write an MP4 (real time, 25 fps) of the first held-out seed of --video-policy to this path"""
    replay: str | None = None
    """write an interactive 3D replay (self-contained HTML) of the first held-out seed of --video-policy"""
    video_policy: str | None = None
    """the policy (its row label, e.g. expert, residual_ppo) of --video and --replay (default: the first)"""
    ray_address: str | None = None
    """split each policy's seeds over Ray tasks: local (start Ray here), auto (the running cluster), host:port"""
    chunks: int | None = None
    """Ray tasks per policy (default: the cluster's CPUs)"""
    trust_pickle: bool = False
    """also fly model folders of the earlier pickle format (model.zip, vecnormalize.pkl); UNSAFE: unpickling runs
    any code they hold, so only for folders you made or trust (agents/convert_checkpoint.py converts one once)"""


def _run_label(path: str) -> str:
    parts = [p for p in os.path.normpath(path).split(os.sep) if p]
    tail = [p for p in parts if p not in ("best",) and not p.startswith("step_") and p != "checkpoints"]
    return tail[-1] if tail else parts[-1]


def model_labels(kind: str, paths: tuple[str, ...]) -> list[str]:
    """Row labels of the model folders of one policy: ``kind`` for one folder, ``kind[<run>]``
    for several (the run folder's name, without ``best/`` or a checkpoint's ``step_<n>``).

    Raises:
        SystemExit: two folders would share a label (e.g. ``runs/a/best`` and
            ``runs/a/checkpoints/step_100``, or ``x/run`` and ``y/run``).
    """
    if len(paths) == 1:
        return [kind]
    labels = [f"{kind}[{_run_label(p)}]" for p in paths]
    seen: dict[str, str] = {}
    for label, p in zip(labels, paths, strict=True):
        if label in seen:
            raise SystemExit(f"model folders {seen[label]!r} and {p!r} would both be labelled {label!r}; "
                             "evaluate them in separate runs or rename a run folder")
        seen[label] = p
    return labels


def _check_mode(path: str, residual: bool, scenario=None, trust_pickle: bool = False) -> None:
    if not (trust_pickle and legacy_model(path)):
        verify_model_folder(path)  # every file against its manifest, before anything is read from the folder
    if scenario is not None and (why := misfit(path, scenario)):
        raise SystemExit(f"{path} cannot fly {scenario.name!r}: {why}")
    mode = read_run_config(path).get("action_mode", "")
    if mode.startswith("residual") != residual:
        flag = "--model" if residual else "--ppo-model"
        raise SystemExit(f"{flag} {path}: that run was trained in action_mode={mode!r}; --model takes residual runs, "
                         "--ppo-model pure PPO (wrench) runs")


def misfit(path: str, scenario) -> str | None:
    """Why the model in ``path`` cannot fly ``scenario`` (``None``: it can): its observation has one
    neighbour slot per neighbour of the most connected vehicle of the scenario it trained on."""
    name = read_run_config(path).get("scenario")
    with warnings.catch_warnings():  # pyramid_ambiguous warns on construction, by design
        warnings.simplefilter("ignore")
        trained = make_scenario(name).graph.max_degree
    if trained != scenario.graph.max_degree:
        return (f"it observes {trained} neighbour slots ({name!r}) and {scenario.name!r} has "
                f"{scenario.graph.max_degree}; train one on this scenario")
    return None


def shipped_models(name: str, flag: str, shipped: str, scenario, notes: list[str]) -> tuple[str, ...]:
    """The model folders of policy ``name`` when ``flag`` gave none: the shipped checkpoint ``shipped``
    if it exists and can fly ``scenario``, else none; a note says which."""
    if not os.path.isdir(shipped):
        notes.append(f"{name}: skipped (no {flag} folder given and no shipped checkpoint)")
        return ()
    if why := misfit(shipped, scenario):
        notes.append(f"{name}: skipped (no {flag} given, and the shipped checkpoint cannot fly {scenario.name!r}: "
                     f"{why})")
        return ()
    notes.append(f"{name}: no {flag} given, flying the shipped checkpoint {shipped}")
    return (shipped,)


class _PolicyBars:
    """``on_step(name, t, t_end)`` of :func:`rl_eval.evaluate`: one simulated-time bar per policy."""

    def __init__(self, prefix: str = "") -> None:
        self.prefix, self.name, self.bar = prefix, None, None

    def __call__(self, name: str, t: float, t_end: float) -> None:
        if name != self.name:
            self.close()
            self.name, self.bar = name, SimTimeBar(self.prefix + name)
        self.bar(t, t_end)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        self.name, self.bar = None, None


def write_example(result: rl_eval.EvalResult, name: str, scenario: str, video: str | None,
                  replay: str | None) -> list[str]:
    """The MP4 and/or HTML replay of policy ``name``'s first seed (its kept example trajectory)."""
    ex = result.policies[name].example
    sc = make_scenario(scenario)
    written = []
    if video:
        from quadformation_env.envs.render import write_video

        with SimTimeBar(f"video of {name}") as frames:
            written.append(write_video(video, sc, ex["t"], ex["positions"], target=ex["target"], progress=frames)[0])
    if replay:
        from quadformation_env.harness.replay import write_replay

        status(f"writing the replay of {name} ...")
        written.append(write_replay(replay, sc, ex["t"], ex["positions"], ex["target"],
                                    title=f"{name} on {scenario}, seed {result.seeds[0]}"))
    return written


def build_specs(args: Args, notes: list[str]) -> dict:
    specs: dict = {}
    sc = make_scenario(args.scenario)
    residual_labels = []
    for name in args.policies:
        if name == "expert":
            specs["expert"] = expert_spec()
        elif name == "expert_retuned":
            base = scenario_gains(sc)
            if args.retuned_k_t is not None:
                k = float(args.retuned_k_t)
                notes.append(f"expert_retuned: k_T = {k:g} given on the command line (default {base.k_T:g})")
            else:
                status(f"expert_retuned: grid search of k_T over {', '.join(f'{v:g}' for v in args.retune_grid)} "
                       f"(and the default) on the {len(rl_eval.SELECTION_SEEDS)} selection seeds")
                bars = _PolicyBars("retune ")
                try:
                    rt = rl_eval.retune_interception_gain(args.scenario, rl_eval.SELECTION_SEEDS, args.duration,
                                                          grid=args.retune_grid, on_step=bars)
                finally:
                    bars.close()
                write_json(rt.to_dict(), os.path.join(args.out, "retune.json"))
                k = rt.k_T
                grid = "; ".join(f"k_T {r['k_T']:g}: {r['failed']} failed, interception "
                                 f"{r['interception_mean_m']:.3g} m (whole episode)" for r in rt.table)
                notes.append(f"expert_retuned: k_T = {k:g} (default {rt.default_k_T:g}) by the grid search on the "
                             f"selection seeds {rl_eval.SELECTION_SEEDS[0]}..{rl_eval.SELECTION_SEEDS[-1]} ({grid})")
            specs["expert_retuned"] = expert_spec(dataclasses.replace(base, k_T=k), label="expert_retuned")
        elif name in ("residual", "residual_ppo"):
            models = args.model or shipped_models("residual", "--model", SHIPPED_RESIDUAL, sc, notes)
            for variant in ((False, True) if args.safety_off else (False,)):
                for path, label in zip(models, model_labels(name, models), strict=True):
                    _check_mode(path, residual=True, scenario=sc, trust_pickle=args.trust_pickle)
                    kw = {}
                    if variant:
                        label += "[safety off]"
                        kw["env_kwargs"] = {"safety": SafetyLayer(enabled=False)}
                    specs[label] = sb3_spec(path, label=label, trust_pickle=args.trust_pickle, **kw)
                    residual_labels.append(label)
        elif name == "ppo":
            if not args.ppo_model:
                notes.append("ppo: skipped (no --ppo-model folder given)")
            for path, label in zip(args.ppo_model, model_labels("ppo", args.ppo_model), strict=True):
                _check_mode(path, residual=False, scenario=sc, trust_pickle=args.trust_pickle)
                specs[label] = sb3_spec(path, label=label, trust_pickle=args.trust_pickle)
        elif name in MARL_POLICIES:
            flag = f"--{name.replace('_', '-')}-model"
            models = getattr(args, f"{name}_model") or shipped_models(
                name, flag, os.path.join(CHECKPOINTS, SHIPPED_CHECKPOINTS[name]), sc, notes)
            for path, label in zip(models, model_labels(name, models), strict=True):
                _check_mode(path, residual=False, scenario=sc, trust_pickle=args.trust_pickle)
                specs[label] = sb3_spec(path, label=label, trust_pickle=args.trust_pickle)
        elif name == "hover":
            specs["hover"] = hover_spec()
        elif name == "random":
            specs["random"] = random_spec()
        elif name == "gradient":
            specs["gradient"] = gradient_spec()
        elif name == "velocity_law":
            specs["velocity_law"] = velocity_law_spec()
        else:
            raise SystemExit(f"unknown policy {name!r}; choose from {ALL_POLICIES + MARL_POLICIES} (or residual_ppo)")
    return specs


def curve_group(config: dict) -> str:
    """The learning-curve group of a run's ``config.json``: its learner and action mode
    (``"residual_ppo (residual_velocity)"``, ``"ippo (velocity)"``, ``"mappo (velocity)"``, ...),
    then role features and the training reward's changes where the run has them
    (``"ippo (velocity, role features, target=1.2 target_share=0)"``)."""
    mode = config.get("action_mode", "?")
    if mode in RESIDUAL_MODES:
        return f"residual_ppo ({mode})"
    extra = (["role features"] if config.get("role_features") else []) + (
        [" ".join(config["reward"])] if config.get("reward") else [])
    return f"{config.get('algo', 'ippo')} ({', '.join([mode, *extra])})"


def check_args(args: Args) -> None:
    """Refuse, before any work, what the command line gets wrong: an unknown policy, no episodes,
    an output path that cannot be written (:class:`~quadformation_env.harness.cli.UsageError`)."""
    known = (*ALL_POLICIES, "residual_ppo", *MARL_POLICIES)
    for name in args.policies:
        if name not in known:
            raise UsageError(f"--policies {name}: unknown policy {name!r}; choose from {', '.join(known)}")
    if args.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {args.episodes}")
    if args.chunks is not None and args.chunks < 1:
        raise UsageError(f"--chunks must be at least 1, got {args.chunks}")
    check_output_dir(args.out, "--out")
    for flag, path in (("--video", args.video), ("--replay", args.replay)):
        if path:
            check_output_file(path, flag)


def main(args: Args) -> rl_eval.EvalResult:
    check_args(args)
    os.makedirs(args.out, exist_ok=True)
    seeds = rl_eval.held_out_seeds(args.episodes, args.seed_base)
    overlap = set(seeds) & set(rl_eval.SELECTION_SEEDS)
    if overlap:
        raise SystemExit(f"held-out seeds overlap the selection seeds {sorted(overlap)}; choose another --seed-base")
    notes: list[str] = []
    if args.episodes < MIN_REPORT_EPISODES:
        notes.append(f"only {args.episodes} held-out episodes (< {MIN_REPORT_EPISODES}): a smoke run, not a result")
    status(f"evaluate: {' '.join(args.policies)} on {len(seeds)} held-out seeds of '{args.scenario}'; "
           f"outputs to {args.out}")
    specs = build_specs(args, notes)
    if not specs:  # every policy was skipped: say why
        why = [n for n in notes if "skipped" in n] or notes
        raise UsageError("no policies to evaluate" + (": " + "; ".join(why) if why else ""))
    shown = args.video_policy or next(iter(specs), None)
    if (args.video or args.replay) and shown not in specs:
        raise SystemExit(f"--video-policy {shown!r} is not among the evaluated policies {list(specs)}")
    if args.torch_threads is not None and any(s.kind == "sb3" for s in specs.values()):
        import torch

        torch.set_num_threads(int(args.torch_threads))  # one small batch per step: more threads only contend

    bars = _PolicyBars()

    def progress(name, pe):
        bars.close()
        status(f"  {name}: {pe.episodes} episodes in {pe.wall_time:.1f} s")

    if args.ray_address:
        from quadformation_env.harness import distributed

        remote = {k: dataclasses.replace(s, model_dir=os.path.abspath(s.model_dir)) if s.model_dir else s
                  for k, s in specs.items()}  # the workers' working folder may differ
        result = distributed.evaluate(remote, args.scenario, seeds, args.duration, chunks=args.chunks,
                                      address=args.ray_address, progress=progress)
        for k, pe in result.policies.items():
            pe.spec = specs[k].describe()
    else:
        try:
            result = rl_eval.evaluate(specs, args.scenario, seeds, args.duration, progress=progress, on_step=bars)
        finally:
            bars.close()
    for kind in ("residual", "residual_ppo", "ppo", *MARL_POLICIES):
        for off in (False, True):
            runs = [k for k in specs if k.startswith(kind + "[") and k.endswith("[safety off]") == off]
            if len(runs) > 1:
                pooled = f"{kind} (pooled {len(runs)} runs)" + ("[safety off]" if off else "")
                result.policies[pooled] = result.pooled(runs, pooled)
    result.settings["notes"] = notes
    paths = result.save(args.out, figures=args.figures)
    if args.learning_curves and args.figures:
        groups: dict[str, list[str]] = {}
        for run in args.learning_curves:
            groups.setdefault(curve_group(read_run_config(run)), []).append(run)
        paths["learning_curves"] = rl_eval.plot_learning_curves(groups, os.path.join(args.out, "learning_curves.png"))
    print(result.markdown())
    print("wrote " + ", ".join(sorted(paths.values())))
    extra = write_example(result, shown, args.scenario, args.video, args.replay) if shown else []
    for path in extra:
        print(f"wrote {path}")
    folders = sorted({os.path.dirname(os.path.abspath(p)) for p in [*paths.values(), *extra]})
    status(f"done: outputs in {', '.join(folders)}")
    return result


if __name__ == "__main__":
    run_main(lambda: main(parse_dataclass_args(Args)))
