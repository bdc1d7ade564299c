"""The residual policies against the expert: held-out scenarios, horizons, training seeds, the bar.

>>> from quadformation_env.harness.residual_study import run_study
>>> study = run_study(["runs/residual_s0", "runs/residual_s1", "runs/residual_s2"],
...                   out_dir="results/residual")                        # doctest: +SKIP
>>> print(study.markdown())                                               # doctest: +SKIP

For every scenario and episode length, :func:`run_study` flies the expert, the expert with
its interception gain re-tuned on the selection seeds
(:func:`~quadformation_env.harness.rl_eval.retune_interception_gain`) and every training run's
``best/`` policy on the same held-out seeds (:func:`~quadformation_env.harness.rl_eval.evaluate`),
and checks the bar a residual policy must clear (:data:`BAR`), with the numbers as they come
out:

* on a scenario with model mismatch: the whole-episode mean interception error at least 30 %
  below the expert's; the last-10-s interception and formation errors at most 1.05 x the
  expert's; no collision or overturn; a violation rate no higher than the expert's;
* on the nominal ``"paper"``: the last-10-s errors at most 1.10 x the expert's (do no harm).

The residual's figures are the means over all its episodes (every training seed's policy on
every held-out seed), with a 95 % hierarchical percentile-bootstrap interval beside them
(:func:`~quadformation_env.harness.metrics.bootstrap_interval`: 10 000 resamples, seeded, of the
training seeds and then of the episodes within each drawn seed); the expert's with a
percentile-bootstrap interval over its episodes. Both are clipped to the quantity's range
(errors ``>= 0``, the settle time within the episode). The last-10-s columns are named by the
window they average (:func:`~quadformation_env.harness.rl_eval.steady_window_label`: the whole
episode when it is no longer than 10 s).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import rl_eval
from .metrics import bootstrap_interval
from .policies import expert_spec, sb3_spec
from .runs import atomic_write, to_jsonable, write_json

__all__ = ["BAR", "NOMINAL", "Study", "run_study"]

NOMINAL = "paper"
"""The scenario without model mismatch (the do-no-harm check)."""
BAR = {"whole_interception_ratio": 0.70, "steady_ratio_mismatch": 1.05, "steady_ratio_nominal": 1.10}
"""Residual / expert ratios of the bar (module docstring)."""
STEADY = ("interception_ss_m", "formation_ss_m")
REPORTED = ("interception_mean_m", "interception_ss_m", "formation_mean_m", "formation_ss_m", "settle_time_s")


@dataclass
class Study:
    """Results of :func:`run_study`: one :class:`~quadformation_env.harness.rl_eval.EvalResult` per
    ``(scenario, duration)`` and the rows of the summary."""

    runs: list[str]
    results: dict[tuple[str, float], rl_eval.EvalResult]
    rows: list[dict] = field(default_factory=list)

    def window_label(self) -> str:
        """The steady-state window of the table's columns (:func:`rl_eval.steady_window_label`): one
        label when every horizon has the same window, else ``"last 10 s or the whole episode"``."""
        labels = {rl_eval.steady_window_label(r.steady_window, r.duration) for r in self.results.values()}
        if len(labels) == 1:
            return labels.pop()
        windows = sorted({r.steady_window for r in self.results.values()})
        return f"last {'/'.join(f'{w:g}' for w in windows)} s or the whole episode"

    def markdown(self) -> str:
        """The summary table: expert, re-tuned expert and residual per scenario and horizon, and the bar."""
        w = self.window_label()
        head = (f"| scenario | T (s) | policy | interception, whole episode (m) | interception, {w} (m) | "
                f"formation, whole episode (m) | formation, {w} (m) | settle time (s) | violations | "
                "collision / overturn |")
        lines = [head, "|" + "---|" * 10]
        for r in self.rows:
            for label in ("expert", "expert_retuned", "residual"):
                p = r[label]
                cells = [_fmt(p[k]) for k in ("interception_mean_m", "interception_ss_m", "formation_mean_m",
                                              "formation_ss_m", "settle_time_s")]
                lines.append(f"| `{r['scenario']}` | {r['duration']:g} | {label} | " + " | ".join(cells)
                             + f" | {p['violations']}/{p['episodes']} | {p['collision']} / {p['overturn']} |")
        lines += ["", f"| scenario | T (s) | whole-episode interception vs expert | {w} interception vs expert | "
                  f"{w} formation vs expert | no collision/overturn, violations <= expert | bar |",
                  "|" + "---|" * 7]
        for r in self.rows:
            b = r["bar"]
            whole = f"{b['whole_interception_ratio']:.3f}" + (f" (<= {BAR['whole_interception_ratio']:g})"
                                                              if r["mismatch"] else "")
            safe = "yes" if b["safe"] else "no"
            lines.append(f"| `{r['scenario']}` | {r['duration']:g} | {whole} | {b['interception_ss_ratio']:.3f} "
                         f"(<= {b['steady_limit']:g}) | {b['formation_ss_ratio']:.3f} (<= {b['steady_limit']:g}) | "
                         f"{safe} | {'met' if b['met'] else 'missed'} |")
        lines += ["", "Residual: mean over every training seed's policy on every held-out seed, [95 % hierarchical "
                  "percentile-bootstrap interval: 10 000 resamples of the training seeds and then of the episodes "
                  "within each drawn seed]; expert rows: mean [95 % percentile-bootstrap interval over the "
                  "episodes]. Intervals clipped to the quantity's range (errors >= 0, settle time within [0, T]). "
                  f"Steady-state columns: the {w} of each episode. Ratios: residual mean / expert mean. Per-seed "
                  "figures are in summary.json."]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return to_jsonable({"runs": self.runs, "bar": BAR, "rows": self.rows})

    def save(self, out_dir: str, figures: bool = True) -> dict[str, str]:
        """``summary.md``, ``summary.json``, one folder of evaluation files per scenario and
        horizon and (``figures``) ``error_over_time_<T>s.png``."""
        os.makedirs(out_dir, exist_ok=True)
        paths = {"summary_md": atomic_write(os.path.join(out_dir, "summary.md"), lambda fh: fh.write(
                     self.markdown() + "\n")),
                 "summary_json": write_json(self.to_dict(), os.path.join(out_dir, "summary.json"))}
        for (sc, dur), res in self.results.items():
            res.save(os.path.join(out_dir, f"{sc}_{dur:g}s"), figures=False)
        if figures:
            for dur in sorted({d for _, d in self.results}):
                paths[f"error_over_time_{dur:g}s"] = plot_error_over_time(
                    {sc: r for (sc, d), r in self.results.items() if d == dur},
                    os.path.join(out_dir, f"error_over_time_{dur:g}s.png"))
        return paths


def _fmt(v: dict) -> str:
    if not v.get("n"):
        return "-"
    lo, hi = v["ci95"]
    return f"{v['mean']:.3g} [{lo:.3g}, {hi:.3g}]" if math.isfinite(lo) else f"{v['mean']:.3g}"


def _stats(x, groups=None, bounds=(-math.inf, math.inf)) -> dict:
    """Mean, 95 % percentile-bootstrap interval (hierarchical over ``groups`` when given) and count
    of the finite values of ``x``."""
    x = np.asarray(x, dtype=np.float64)
    fin = x[np.isfinite(x)]
    if not len(fin):
        return {"n": 0}
    lo, hi = bootstrap_interval(x, groups, bounds=bounds)
    return {"mean": float(fin.mean()), "ci95": [lo, hi], "n": int(len(fin))}


def _policy_row(pes: Sequence[rl_eval.PolicyEval]) -> dict:
    """Means over the episodes of ``pes`` pooled; with several policies (training seeds) the
    interval is a hierarchical bootstrap over them and their episodes, with one over its episodes."""
    row: dict = {}
    runs = np.concatenate([np.full(p.episodes, i) for i, p in enumerate(pes)])
    for k in REPORTED:
        pooled = np.concatenate([p.metrics[k] for p in pes])
        s = _stats(pooled, runs if len(pes) > 1 else None, rl_eval.metric_range(k, pes[0].duration))
        if len(pes) > 1 and s.get("n"):
            with np.errstate(invalid="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # a seed with no finite value
                s["per_seed"] = [float(np.nanmean(p.metrics[k])) for p in pes]
        row[k] = s
    m = {k: np.concatenate([p.metrics[k] for p in pes]) for k in ("violated_any", "violated_collision",
                                                                 "violated_overturn", "survived")}
    row.update(episodes=int(len(m["survived"])), violations=int(m["violated_any"].sum()),
               collision=int(m["violated_collision"].sum()), overturn=int(m["violated_overturn"].sum()),
               survived=int(m["survived"].sum()))
    return row


def _bar(scenario: str, expert: dict, residual: dict) -> dict:
    mismatch = scenario != NOMINAL
    limit = BAR["steady_ratio_mismatch"] if mismatch else BAR["steady_ratio_nominal"]

    def ratio(k):
        e, r = expert[k].get("mean", math.nan), residual[k].get("mean", math.nan)
        return r / e if e > 0 else math.nan

    out = {"whole_interception_ratio": ratio("interception_mean_m"),
           "interception_ss_ratio": ratio("interception_ss_m"), "formation_ss_ratio": ratio("formation_ss_m"),
           "steady_limit": limit,
           "safe": residual["collision"] == 0 and residual["overturn"] == 0 and (
               residual["violations"] / residual["episodes"] <= expert["violations"] / expert["episodes"])}
    ok = out["interception_ss_ratio"] <= limit and out["formation_ss_ratio"] <= limit and out["safe"]
    if mismatch:
        ok = ok and out["whole_interception_ratio"] <= BAR["whole_interception_ratio"]
    out["met"] = bool(ok)
    return out


def run_study(runs: Sequence[str], scenarios: Sequence[str] = ("combined_mismatch", "mismatch", "gusty_wind", NOMINAL),
              durations: Sequence[float] = (60.0, 120.0), episodes: int = 50, seed_base: int = rl_eval.HELD_OUT_BASE,
              out_dir: str | None = None, progress: Callable[[str], None] | None = None) -> Study:
    """Evaluate the runs' ``best/`` policies against the expert (module docstring).

    Args:
        runs: Training run folders (their ``best/`` is flown; a folder without one is flown as given).
        scenarios: Registered scenario names; ``"paper"`` is the do-no-harm check.
        durations: Episode lengths, s (the training horizon and longer ones).
        episodes: Held-out seeds ``seed_base ...`` per policy.
        out_dir: Written as it goes (:meth:`Study.save`), when given.
        progress: Called with a line of text after each evaluation.
    """
    say = progress or (lambda text: None)
    seeds = rl_eval.held_out_seeds(episodes, seed_base)
    models = [os.path.join(r, "best") if os.path.isdir(os.path.join(r, "best")) else r for r in runs]
    labels = [f"residual[{i}]" for i in range(len(models))]
    study = Study(runs=list(runs), results={})
    for sc in scenarios:
        retuned = rl_eval.retune_interception_gain(sc)
        say(f"{sc}: k_T re-tuned to {retuned.k_T:g} on the selection seeds (default {retuned.default_k_T:g})")
        for dur in durations:
            specs = {"expert": expert_spec(), "expert_retuned": expert_spec(retuned.gains, label="expert_retuned"),
                     **{lab: sb3_spec(m, label=lab) for lab, m in zip(labels, models, strict=True)}}
            res = rl_eval.evaluate(specs, sc, seeds, float(dur), keep_example=False)
            res.settings["notes"] = [f"expert_retuned: k_T = {retuned.k_T:g}", *(
                f"{lab}: {m}" for lab, m in zip(labels, models, strict=True))]
            study.results[(sc, float(dur))] = res
            ex, rt = _policy_row([res["expert"]]), _policy_row([res["expert_retuned"]])
            rs = _policy_row([res[lab] for lab in labels])
            row = {"scenario": sc, "duration": float(dur), "mismatch": sc != NOMINAL, "k_T_retuned": retuned.k_T,
                   "expert": ex, "expert_retuned": rt, "residual": rs, "bar": _bar(sc, ex, rs)}
            study.rows.append(row)
            b = row["bar"]
            say(f"{sc}, {dur:g} s: interception whole episode {rs['interception_mean_m']['mean']:.3g} m vs expert "
                f"{ex['interception_mean_m']['mean']:.3g} m (x{b['whole_interception_ratio']:.2f}); "
                f"{rl_eval.steady_window_label(res.steady_window, res.duration)} "
                f"x{b['interception_ss_ratio']:.2f} interception, x{b['formation_ss_ratio']:.2f} formation; "
                f"{rs['violations']}/{rs['episodes']} with a violation; bar {'met' if b['met'] else 'missed'}")
            if out_dir is not None:
                study.save(out_dir, figures=False)
    return study


def plot_error_over_time(results: dict[str, rl_eval.EvalResult], path: str, dpi: int = 120) -> str:
    """Interception and formation error over time, expert against the residual policies (all
    training seeds pooled), one column per scenario: the mean over the episodes and the band
    between their 10th and 90th percentiles."""
    from .plotting import _figure

    fig = _figure((4.0 * len(results), 6.0))
    for j, (sc, res) in enumerate(results.items()):
        axes = (fig.add_subplot(2, len(results), j + 1), fig.add_subplot(2, len(results), len(results) + j + 1))
        groups = {"expert": ["expert"], "residual (all seeds)": [k for k in res.policies if k.startswith("residual[")]}
        for g, (label, names) in enumerate(groups.items()):
            if not names:
                continue
            t = res[names[0]].series["t"]
            for ax, key in zip(axes, ("interception", "formation_rms"), strict=True):
                y = np.concatenate([res[n].series[key] for n in names], axis=1)
                with np.errstate(all="ignore"):
                    mean = np.nanmean(y, axis=1)
                    lo, hi = np.nanpercentile(y, 10, axis=1), np.nanpercentile(y, 90, axis=1)
                col = f"C{g}"
                ax.plot(t, mean, color=col, lw=1.2, label=f"{label}: mean")
                ax.fill_between(t, lo, hi, color=col, alpha=0.25, lw=0, label=f"{label}: 10-90 %")
        axes[0].set(title=f"{sc}, {len(res.seeds)} held-out seeds", ylabel="interception error |p_L - p_T| (m)",
                    yscale="log")
        axes[1].set(xlabel="t (s)", ylabel="formation error, edge RMS (m)", yscale="log")
        for ax in axes:
            ax.grid(alpha=0.3, which="both")
        axes[0].legend(fontsize=7)
    return atomic_write(path, lambda fh: fig.savefig(fh, dpi=dpi, format="png"), binary=True)
