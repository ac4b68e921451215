"""The letter's figures from a sweep folder and the training logs: ``python -m policies.evaluation.figures DIR``.

- ``fig3.png``: against the number of UAVs, a line per policy with its 95 % interval: EE (Mbit/J), EE relative to
  MAD-DDQN on the same worlds (paired interval), outage, and energy per episode relative to MAD-DDQN's (from
  ``DIR/results.json`` of :mod:`policies.evaluation.grid`); the title names the set-up and the trials per cell.
- ``fig4.png``: EE against training episode, one panel per fleet size, from the shipped policies in
  ``--checkpoints``: the validation snapshots a policy's metadata records (``selection.snapshots``: frozen, greedy,
  on validation worlds), else its ``*_metrics.csv`` (the EE of the exploring policy logged during training), each
  apart: frozen curves above, logged ones below; one colour per policy family throughout.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import re
import sys
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = ["fig3", "fig4", "main", "training_curves"]

log = logging.getLogger(__name__)

# The committed figures (README, docs/reproduction.md): written by --update only.
FIGURES = Path(__file__).resolve().parents[1] / "docs" / "figures"

_FAMILIES = (("mad_ddqn_letter", "MAD-DDQN (letter's recipe)"),
             ("mad_ddqn_letter_authors", "MAD-DDQN (letter's recipe, authors' set-up)"),
             ("mad_ddqn", "MAD-DDQN"), ("maddpg", "MADDPG"))


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# One colour per policy in every figure (matplotlib's tab10, in this order); other names take the next ones.
_COLOURS = {"mad-ddqn": "tab:blue", "mad-ddqn-letter": "tab:orange", "random": "tab:gray", "hover": "tab:olive",
            "climb": "tab:brown", "grid": "tab:green", "kmeans": "tab:purple", "maddpg": "tab:red",
            "MAD-DDQN": "tab:blue", "MAD-DDQN (letter's recipe)": "tab:orange",
            "MAD-DDQN (letter's recipe, authors' set-up)": "tab:pink", "MADDPG": "tab:red"}
_SETUPS = {"letter": "the letter's set-up (random worlds)", "authors": "the authors' set-up (their one fixed map)"}


def _colour(name: str) -> str | None:
    return _COLOURS.get(Path(name).stem if "/" in name else name)


def fig3(results: dict[str, Any], path: Path) -> Path:
    """Against the number of UAVs, one line per policy with its 95 % interval: EE (Mbit/J), EE relative to
    MAD-DDQN on the same worlds (paired interval), outage, and energy per episode relative to MAD-DDQN's (the
    absolute energies differ by a few per cent and would lie on one another)."""
    plt = _pyplot()
    rows = results["rows"]
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    reference = {r["uavs"]: r for r in rows if r["policy"] == "mad-ddqn"}
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.6), layout="constrained")
    for name in policies:
        mine = sorted((r for r in rows if r["policy"] == name), key=lambda r: r["uavs"])
        style = {"marker": "o", "capsize": 3, "color": _colour(name), "label": Path(name).stem if "/" in name else name}
        x = [r["uavs"] for r in mine]
        axes[0].errorbar(x, [r["ee_bpj_mean"] / 1e6 for r in mine], yerr=[r["ee_bpj_ci95"] / 1e6 for r in mine],
                         **style)
        paired = [r for r in mine if r.get("ee_bpj_ratio") is not None]
        axes[1].errorbar([r["uavs"] for r in paired], [r["ee_bpj_ratio"] for r in paired],
                         yerr=[r["ee_bpj_ratio_ci95"] for r in paired], **style)
        axes[2].errorbar(x, [100 * r["outage_mean"] for r in mine], yerr=[100 * r["outage_ci95"] for r in mine],
                         **style)
        ref = [(r, reference[r["uavs"]]) for r in mine if r["uavs"] in reference]
        axes[3].errorbar([r["uavs"] for r, _ in ref], [r["energy_j_mean"] / m["energy_j_mean"] for r, m in ref],
                         yerr=[r["energy_j_ci95"] / m["energy_j_mean"] for r, m in ref], **style)
    labels = ("EE (Mbit/J)", "EE / MAD-DDQN's (paired, same worlds)", "outage (%)",
              "energy per episode / MAD-DDQN's")
    for ax, label in zip(axes, labels, strict=True):
        ax.set_xticks(sorted({r["uavs"] for r in rows}))
        ax.set_xlabel("number of UAVs")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in (axes[1], axes[3]):
        ax.axhline(1.0, color="grey", lw=0.8)
    meta = results.get("meta", {})
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside lower center", ncol=len(names), fontsize=9)
    setup = _SETUPS.get(meta.get("setup", "letter"), meta.get("setup"))
    fig.suptitle(f"Fig. 3 (ours), {setup}: {meta.get('episodes')} trials (episodes of {meta.get('steps')} steps) "
                 f"per policy and fleet size, seed {meta.get('seed')}; bars: 95 % intervals", fontsize=11)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def training_curves(folder: Path) -> list[dict[str, Any]]:
    """Per shipped policy file: family, size, label, the episodes and EE of its curve."""
    curves = []
    for meta_path in sorted(folder.glob("*_n*.json")):
        match = re.fullmatch(r"(.+)_n(\d+)", meta_path.stem)
        if match is None:
            continue
        prefix, n = match.group(1), int(match.group(2))
        family = dict(_FAMILIES).get(prefix)
        if family is None:
            continue
        meta = json.loads(meta_path.read_text())
        snapshots = (meta.get("selection") or {}).get("snapshots")
        # A batched run's episode steps n_worlds worlds at once: count the episodes of experience.
        per_episode = int((meta.get("train_config") or {}).get("n_worlds", 1))
        if snapshots:
            curves.append({"family": family, "uavs": n, "kind": "frozen, validation worlds",
                           "episode": [s[0] * per_episode for s in snapshots], "ee_bpj": [s[1] for s in snapshots]})
            continue
        metrics = folder / f"{prefix}_n{n}_metrics.csv"
        if metrics.is_file():
            with open(metrics) as fh:
                rows = list(csv.DictReader(fh))
            column = "episode" if rows and "episode" in rows[0] else "episodes"
            curves.append({"family": family, "uavs": n, "kind": "logged during training",
                           "episode": [int(float(r[column])) * per_episode for r in rows],
                           "ee_bpj": [float(r["ee_bpj"]) for r in rows]})
    return curves


def _smooth(values: list[float], window: int) -> list[float]:
    out, total = [], 0.0
    for i, v in enumerate(values):
        total += v - (values[i - window] if i >= window else 0.0)
        out.append(total / min(i + 1, window))
    return out


def fig4(curves: list[dict[str, Any]], path: Path) -> Path:
    """EE against training episode, per fleet size: above, what the frozen, greedy policy scored on validation
    worlds at each snapshot (the figure to judge a policy by); below, what the exploring policy scored while it
    trained (logged, mean of 10). One colour per policy family in every panel; one legend for all."""
    plt = _pyplot()
    sizes = sorted({c["uavs"] for c in curves}) or [0]
    kinds = (("frozen, validation worlds", "frozen, greedy, validation worlds"),
             ("logged during training", "logged while training (exploring)"))
    fig, axes = plt.subplots(2, len(sizes), figsize=(3.2 * len(sizes), 6.4), layout="constrained", squeeze=False)
    seen: dict[str, Any] = {}
    for col, n in enumerate(sizes):
        for row, (kind, title) in enumerate(kinds):
            ax = axes[row][col]
            for c in (c for c in curves if c["uavs"] == n and c["kind"] == kind):
                window = 10 if kind == "logged during training" and len(c["episode"]) > 50 else 1
                line, = ax.plot(c["episode"], [v / 1e6 for v in _smooth(c["ee_bpj"], window)],
                                color=_colour(c["family"]), lw=1.4)
                seen.setdefault(c["family"], line)
            ax.set_title(f"{n} UAVs: {title}" if col == 0 else f"{n} UAVs", fontsize=9)
            ax.grid(alpha=0.3)
            if row == 1:
                ax.set_xlabel("training episodes")
            if col == 0:
                ax.set_ylabel("episode EE (Mbit/J)")
            if not ax.lines:
                ax.text(0.5, 0.5, "none", transform=ax.transAxes, ha="center", va="center", color="grey")
    fig.legend(list(seen.values()), list(seen), loc="outside lower center", ncol=len(seen), fontsize=9)
    fig.suptitle("Fig. 4 (ours): EE against training episode, the shipped policies (a batched episode of B worlds "
                 "counts as B); top row frozen on validation worlds, bottom row logged while exploring", fontsize=10)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    p = argparse.ArgumentParser(prog="python -m policies.evaluation.figures", description="Fig. 3 and 4 as PNG.")
    p.add_argument("dir", type=Path, help="a sweep folder (results.json)")
    p.add_argument("--checkpoints", type=Path, default=Path(str(resources.files("policies").joinpath("checkpoints"))),
                   help="folder of policy files and their *_metrics.csv (default: the shipped ones)")
    p.add_argument("--out", type=Path, metavar="DIR", help="where the PNGs go (default: DIR, the sweep folder)")
    p.add_argument("--update", action="store_true",
                   help="write the committed figures, docs/figures/fig3.png and fig4.png, instead")
    args = p.parse_args(argv)
    if args.update and args.out is not None:
        p.error("--update writes docs/figures; give --out DIR or --update, not both")
    results_path = args.dir / "results.json"
    if not results_path.is_file():
        print(f"figures: no results.json in {args.dir}; run python -m policies.evaluation.grid --out {args.dir} first",
              file=sys.stderr)
        return 2
    out = FIGURES if args.update else (args.out or args.dir)
    out.mkdir(parents=True, exist_ok=True)
    log.info("wrote %s", fig3(json.loads(results_path.read_text()), out / "fig3.png"))
    curves = training_curves(args.checkpoints)
    if not curves:
        log.info("note: no training curves in %s", args.checkpoints)
    log.info("wrote %s", fig4(curves, out / "fig4.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
