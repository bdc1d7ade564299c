"""The expert on variants of the paper's scenario: gains, options, targets and control rates.

Each row flies one 60 s episode (seed 0) of the paper's scenario with one change: a gain or
option of :class:`quadformation_env.ExpertGains`, a scenario field, or the control rate. The
expert runs hosted in the env (``action_mode="residual"`` with a zero residual, which flies
:class:`quadformation_env.ExpertPolicy` bit for bit) so that rates below 200 Hz, which
``ExpertPolicy`` refuses in wrench mode, can be flown too. Prints the markdown tables of
``docs/controller.md`` §12.2 and §12.3 and writes them with every figure as JSON::

    python baselines/expert_variants.py                 # 17 episodes of 60 s; about 8 minutes on 2 shared cores
    python baselines/expert_variants.py --out outputs/expert_variants

Columns: settle (every ``|e_ij|`` below 0.05 m for good), the largest ``|e_ij|`` after 20 s, the
mean interception error over the last 10 s, the minimum distance over all pairs, the largest
tilt after 1 s, the largest commanded ``|tau_k|`` overall and after 1 s, and the number of agent
steps (2 ms each at 500 Hz) with an edge outside the funnel.
"""

from __future__ import annotations

import math
import os

import numpy as np
from gymnasium.utils import seeding

from quadformation_env.control import ExpertGains
from quadformation_env.envs.core import FormationSim
from quadformation_env.harness.cli import argument_parser, check_output_dir, nonnegative_int, run_main
from quadformation_env.harness.evaluation import settle_time
from quadformation_env.harness.progress import status
from quadformation_env.harness.runs import write_json
from quadformation_env.scenarios import Funnel, make_scenario

GAIN_VARIANTS: tuple[tuple[str, dict, dict], ...] = (
    ("defaults", {}, {}),
    ("no disturbance, no sensor noise", {}, {"disturbance": None, "sensor_noise": None}),
    ("k_l = 0 (the paper's structure, scaled gain)", {"k_l": 0.0}, {}),
    ("k0 = 1", {"k0": 1.0}, {}),
    ("the paper's k = 10, k_l = 0", {"k_const": 10.0, "k_l": 0.0}, {}),
    ("funnel L_inf = U_inf = 0.1", {}, {"funnel": Funnel(L_inf=0.1, U_inf=0.1)}),
    ("k0 = 1, k_l = 0, funnel L_inf = U_inf = 0.1", {"k0": 1.0, "k_l": 0.0},
     {"funnel": Funnel(L_inf=0.1, U_inf=0.1)}),
    ('feedforward = "jacobi"', {"feedforward": "jacobi"}, {}),
    ('tilt_law = "ibl_bregman"', {"tilt_law": "ibl_bregman"}, {}),
    ('alpha_dot = "levant"', {"alpha_dot": "levant"}, {}),
)
"""(label, ExpertGains fields, scenario fields) of the rows on the paper's scenario."""

TARGET_VARIANTS: tuple[tuple[str, dict | None], ...] = (
    ("aggressive_target, default gains (omega_o = 4, k_T = 0.5)", {}),
    ("aggressive_target, the scenario's gains (omega_o = 8, k_T = 1)", None),
)
"""(label, ExpertGains fields or None for the scenario's own) of the rows on ``aggressive_target``."""

RATES_HZ = (500, 200, 100, 50, 25)
"""Control rates of the rate table, Hz."""


def fly(scenario: str = "paper", gains: dict | None = None, hz: float = 500.0, seed: int = 0, **fields) -> dict:
    """One episode of the hosted expert; returns the row's figures (see the module docstring)."""
    sc = make_scenario(scenario, control_dt=1.0 / hz, **fields)
    expert_gains = ExpertGains(**(dict(sc.expert_gains) if gains is None else gains))
    sim = FormationSim(sc, 1, action_mode="residual", agent_dt=sc.control_dt, expert_gains=expert_gains)
    sim.reset([seeding.np_random(seed)[0]])
    i, j = sim.edges[:, 0], sim.edges[:, 1]
    zero = np.zeros((1, sc.n, sim.action_dim))
    t, err, icpt, tilt, torque = [], [], [], [], []
    funnel_steps, reason = 0, ""
    d_min = math.inf
    for _ in range(sim.max_steps):
        r = sim.step(zero)
        x = sim.x[0]
        t.append(float(r.info["time"][0]))
        err.append(float(np.max(np.abs(np.linalg.norm(x[i, :3] - x[j, :3], axis=1) - sim.edge_d))))
        icpt.append(float(r.info["interception_error"][0]))
        b3z = 1.0 - 2.0 * (x[:, 7] ** 2 + x[:, 8] ** 2)  # quaternion [w, x, y, z] at 6:10
        tilt.append(math.degrees(math.acos(float(np.clip(b3z.min(), -1.0, 1.0)))))
        torque.append(float(np.max(sim.sample_torque_peak[0])))
        d_min = min(d_min, float(np.min(r.info["margin_collision"][0])) + sc.constraints.collision_distance)
        funnel_steps += int(np.any(r.info["cost_funnel"][0] > 0))
        if r.terminated[0] or r.truncated[0]:
            reason = str(r.info["termination_reason"][0])
            break
    t, err, icpt, tilt, torque = map(np.asarray, (t, err, icpt, tilt, torque))
    late, after1 = t >= 20.0, t >= 1.0
    return {
        "end_s": float(t[-1]),
        "termination": reason,
        "settle_s": settle_time(t, err) if reason == "" else None,
        "max_err_after_20s_m": float(err[late].max()) if late.any() else None,
        "interception_last10s_m": float(icpt[t >= t[-1] - 10.0].mean()),
        "min_distance_m": d_min,
        "max_tilt_after_1s_deg": float(tilt[after1].max()) if after1.any() else None,
        "torque_peak_Nm": float(torque.max()),
        "torque_peak_after_1s_Nm": float(torque[after1].max()) if after1.any() else None,
        "funnel_steps": funnel_steps,
    }


def _cell(v, fmt: str) -> str:
    return "–" if v is None else format(v, fmt)


def markdown(rows: list[dict], first: str) -> str:
    """A markdown table of rows from :func:`fly` with their ``label``."""
    lines = [f"| {first} | settle s | max \\|e\\| after 20 s, m | interception, last 10 s, m | min distance m | "
             "max tilt after 1 s, ° | peak \\|τ\\| overall / after 1 s, N·m | steps outside the funnel | ended |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        settle = "never" if r["settle_s"] is None else f"{r['settle_s']:.1f}"
        ended = f"{r['termination']} at {r['end_s']:.2f} s" if r["termination"] else "–"
        lines.append(
            f"| {r['label']} | {settle} | {_cell(r['max_err_after_20s_m'], '.3f')} | "
            f"{r['interception_last10s_m']:.3f} | {r['min_distance_m']:.3f} | "
            f"{_cell(r['max_tilt_after_1s_deg'], '.0f')} | {r['torque_peak_Nm']:.0f} / "
            f"{_cell(r['torque_peak_after_1s_Nm'], '.0f')} | {r['funnel_steps']} | {ended} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argument_parser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=nonnegative_int, default=0, help="reset seed")
    p.add_argument("--out", default=os.path.join("outputs", "expert_variants"), help="output folder")
    args = p.parse_args(argv)
    check_output_dir(args.out, "--out")
    variants, rates = [], []
    for label, gains, fields in GAIN_VARIANTS:
        status(f"expert_variants: {label}")
        variants.append({"label": label, **fly("paper", gains, seed=args.seed, **fields)})
    for label, gains in TARGET_VARIANTS:
        status(f"expert_variants: {label}")
        variants.append({"label": label, **fly("aggressive_target", gains, seed=args.seed)})
    for hz in RATES_HZ:
        status(f"expert_variants: {hz} Hz")
        rates.append({"label": f"{hz} Hz", **fly("paper", hz=hz, seed=args.seed)})
    print(f"## The expert on variants of 'paper' (60 s, seed {args.seed})\n")
    print(markdown(variants, "variant"))
    print("\n## Control rate\n")
    print(markdown(rates, "expert rate"))
    path = write_json({"variants": variants, "rates": rates}, os.path.join(args.out, "expert_variants.json"))
    status(f"done: wrote {path}")
    return 0


if __name__ == "__main__":
    run_main(main)
