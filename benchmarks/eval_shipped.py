"""Shipped MAD-DDQN policies (both recipes) against the baselines on the same Monte-Carlo worlds.

    python benchmarks/eval_shipped.py [--episodes 200] [--steps 1500]   # writes runs/bench-*/shipped.json (or --update)

Per fleet size with a shipped policy: the project's recipe (``mad_ddqn_nN``), the letter's (``mad_ddqn_letter_nN``),
random, hover, climb, the grid at 350 m (the issue's) and the grid at its best altitude for N
(``policies.baselines.grid.TUNED_ALTITUDE_M``), every one on the same seeded worlds (a seed no training or
validation run draws from). Reported: EE with the 95 % interval of the mean, outage, energy, and each policy's EE
ratio to random and to both grids with a paired 95 % bootstrap interval (the same worlds resampled together).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import parse_args, write  # noqa: E402

from policies.baselines import ClimbPolicy, GridPolicy, HoverPolicy, RandomPolicy  # noqa: E402
from policies.baselines.grid import TUNED_ALTITUDE_M  # noqa: E402
from policies.checkpoint import load_policy  # noqa: E402
from policies.evaluation.evaluate import evaluate  # noqa: E402
from policies.mdp import AgentSpec  # noqa: E402
from policies.progress import StepProgress  # noqa: E402
from sim_bridge.world import load_scenario  # noqa: E402

CHECKPOINTS = Path(__file__).resolve().parents[1] / "policies" / "checkpoints"
SEED = 20_220_808  # evaluation worlds: never a training episode's (SeedSequence(seed, (0, ep))) nor validation's
REFERENCES = ("random", "grid_350m", "grid_tuned")


def ratio_interval(a: np.ndarray, b: np.ndarray, rng: np.random.Generator, n_boot: int = 4000) -> list[float]:
    """Paired bootstrap 95 % interval of mean(a) / mean(b) over the same worlds."""
    idx = rng.integers(0, len(a), size=(n_boot, len(a)))
    ratios = a[idx].mean(axis=1) / b[idx].mean(axis=1)
    return [float(np.quantile(ratios, 0.025)), float(np.quantile(ratios, 0.975))]


def fleet_sizes() -> list[int]:
    sizes = {int(p.stem.rsplit("_n", 1)[-1]) for p in CHECKPOINTS.glob("mad_ddqn*_n*.safetensors")}
    return sorted(sizes)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--steps", type=int, default=1500)
    args = parse_args(p)
    figures: dict[str, object] = {"episodes": args.episodes, "steps": args.steps, "seed": SEED}
    rng = np.random.default_rng(0)
    grid = [(n, load_scenario(None, {"uav.count": n})) for n in fleet_sizes()]
    grid = [(n, scenario, shipped_and_baselines(n, scenario)) for n, scenario in grid]
    total = sum(len(policies) for *_, policies in grid) * args.episodes * args.steps
    with StepProgress(total, "eval_shipped") as bar:
        for n, scenario, policies in grid:
            bar.note(f"{n} UAVs")
            runs = {name: evaluate(pol, scenario, episodes=args.episodes, steps=args.steps, seed=SEED,
                                   advance=bar.advance) for name, pol in policies.items()}
            report(n, runs, policies, figures, rng)
    print(f"wrote {write('shipped', figures)}")
    print(readme_table(figures))


def shipped_and_baselines(n: int, scenario) -> dict[str, object]:
    """The shipped policies for ``n`` UAVs and the baselines they are judged against."""
    spec = AgentSpec.from_scenario(scenario)
    policies: dict[str, object] = {}
    for label, prefix in (("mad_ddqn", "mad_ddqn"), ("mad_ddqn_letter", "mad_ddqn_letter")):
        path = CHECKPOINTS / f"{prefix}_n{n}.safetensors"
        if path.is_file():
            policies[label] = load_policy(path, n_agents=n)
    policies.update({"random": RandomPolicy(seed=1), "hover": HoverPolicy(), "climb": ClimbPolicy(),
                     "grid_350m": GridPolicy(spec, 350.0),
                     "grid_tuned": GridPolicy(spec, TUNED_ALTITUDE_M.get(n, 350.0))})
    return policies


def report(n: int, runs: dict, policies: dict, figures: dict, rng: np.random.Generator) -> None:
    """``figures[f"n{n}"]``: each policy's EE with its interval and its ratios to the references; and a line each."""
    per = {name: np.array(r["per_episode_ee_bpj"]) for name, r in runs.items()}
    entry: dict[str, object] = {"grid_tuned_altitude_m": TUNED_ALTITUDE_M.get(n, 350.0)}
    for name, r in runs.items():
        row = {k: r[k] for k in ("ee_bpj", "ee_bpj_sem", "outage", "energy_j", "jain")}
        # The 95 % interval of the mean (Student t), as uav-eval prints it (+-) and the sweep's table.
        row["ee_bpj_ci95"] = [r["ee_bpj"] - r["ee_bpj_ci95"], r["ee_bpj"] + r["ee_bpj_ci95"]]
        for ref in REFERENCES:
            row[f"x_{ref}"] = float(per[name].mean() / per[ref].mean())
            row[f"x_{ref}_ci95"] = ratio_interval(per[name], per[ref], rng)
        meta = getattr(policies[name], "metadata", None)
        if meta is not None:
            row["recipe"] = meta.get("recipe", "letter")
            row["budget"] = meta.get("budget")
        entry[name] = row
    figures[f"n{n}"] = entry
    for name, row in entry.items():
        if isinstance(row, dict):
            half = (row["ee_bpj_ci95"][1] - row["ee_bpj"]) / 1e6
            print(f"N={n:2d} {name:16s} EE {row['ee_bpj'] / 1e6:6.3f} +- {half:5.3f} (95 %) "
                  f"Mbit/J  x random {row['x_random']:.2f} [{row['x_random_ci95'][0]:.2f}, "
                  f"{row['x_random_ci95'][1]:.2f}]  x grid350 {row['x_grid_350m']:.2f}  x grid_tuned "
                  f"{row['x_grid_tuned']:.2f} [{row['x_grid_tuned_ci95'][0]:.2f}, "
                  f"{row['x_grid_tuned_ci95'][1]:.2f}]  outage {100 * row['outage']:.1f} %", flush=True)


def readme_table(figures: dict) -> str:
    """The README's table of shipped policies and references, from the figures of :func:`main`."""
    lines = ["| fleet | policy | EE Mbit/J (95 % CI) | x random | x grid 350 m | x grid, best altitude | outage |",
             "|---|---|---|---|---|---|---|"]
    names = {"mad_ddqn": "MAD-DDQN", "mad_ddqn_letter": "MAD-DDQN, letter",
             "random": "random", "climb": "climb", "grid_350m": "grid 350 m", "grid_tuned": "grid, best altitude"}

    def ratio(row, ref):
        lo, hi = row[f"x_{ref}_ci95"]
        return f"{row[f'x_{ref}']:.2f} [{lo:.2f}, {hi:.2f}]"

    for key, entry in figures.items():
        if not key.startswith("n"):
            continue
        for name, label in names.items():
            row = entry.get(name)
            if row is None:
                continue
            if name == "grid_tuned":
                label = f"grid {entry['grid_tuned_altitude_m']:.0f} m (best)"
            if name.startswith("mad_ddqn"):
                label = f"MAD-DDQN, `{row.get('recipe', 'letter')}` recipe"
            lo, hi = row["ee_bpj_ci95"]
            lines.append(f"| {key[1:]} UAVs | {label} | {row['ee_bpj'] / 1e6:.2f} ({lo / 1e6:.2f}-{hi / 1e6:.2f}) | "
                         f"{ratio(row, 'random')} | {ratio(row, 'grid_350m')} | {ratio(row, 'grid_tuned')} | "
                         f"{100 * row['outage']:.1f} % |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
