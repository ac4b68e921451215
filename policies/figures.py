"""The letter's figures from a sweep folder and the training logs: ``python -m policies.figures DIR``.

- ``fig3.png``: against the number of UAVs, a line per policy with its 95 % interval: EE normalised by MAD-DDQN's
  mean on the same worlds (paired interval), outage, and total energy per episode (from ``DIR/results.json`` of
  :mod:`policies.sweep`).
- ``fig4.png``: EE against training episode, one panel per fleet size, from the shipped policies in
  ``--checkpoints``: the validation snapshots a policy's metadata records (``selection.snapshots``: frozen, greedy,
  on validation worlds), else its ``*_metrics.csv`` (the EE of the exploring policy logged during training), each
  labelled with which it is.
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

_FAMILIES = (("mad_ddqn_letter", "MAD-DDQN (letter's recipe)"),
             ("mad_ddqn_letter_authors", "MAD-DDQN (letter's recipe, authors' set-up)"),
             ("mad_ddqn", "MAD-DDQN"), ("maddpg", "MADDPG"))


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fig3(results: dict[str, Any], path: Path) -> Path:
    plt = _pyplot()
    rows = results["rows"]
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4), layout="constrained")
    panels = (("ee_bpj", True, 1.0, "EE / MAD-DDQN's mean EE"), ("outage", False, 100.0, "outage (%)"),
              ("energy_j", False, 1e-3, "total energy per episode (kJ)"))
    for ax, (metric, ratio, scale, label) in zip(axes, panels, strict=True):
        for name in policies:
            mine = sorted((r for r in rows if r["policy"] == name), key=lambda r: r["uavs"])
            key = f"{metric}_ratio" if ratio else f"{metric}_mean"
            mine = [r for r in mine if r[key] is not None]
            if not mine:
                continue
            x = [r["uavs"] for r in mine]
            y = [scale * r[key] for r in mine]
            err = [scale * r[f"{key}_ci95" if ratio else f"{metric}_ci95"] for r in mine]
            ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=Path(name).stem if "/" in name else name)
        ax.set_xticks(sorted({r["uavs"] for r in rows}))
        ax.set_xlabel("number of UAVs")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    meta = results.get("meta", {})
    axes[0].axhline(1.0, color="grey", lw=0.8)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(8, len(labels)), fontsize=8)
    fig.suptitle(f"Fig. 3 (ours): {meta.get('episodes')} episodes x {meta.get('steps')} steps per cell, seed "
                 f"{meta.get('seed')}; 95 % intervals (EE ratio: paired, same worlds)", fontsize=10)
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
    plt = _pyplot()
    sizes = sorted({c["uavs"] for c in curves}) or [0]
    cols = min(3, len(sizes))
    rows = -(-len(sizes) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.4 * cols, 3.6 * rows), constrained_layout=True, squeeze=False)
    for ax in axes.flat[len(sizes):]:
        ax.set_visible(False)
    for ax, n in zip(axes.flat, sizes, strict=False):
        for c in (c for c in curves if c["uavs"] == n):
            window = 10 if c["kind"] == "logged during training" and len(c["episode"]) > 50 else 1
            y = [v / 1e3 for v in _smooth(c["ee_bpj"], window)]
            style = "-" if c["kind"].startswith("frozen") else "--"
            extra = f", mean of {window}" if window > 1 else ""
            ax.plot(c["episode"], y, style, label=f"{c['family']} ({c['kind']}{extra})")
        ax.set_title(f"{n} UAVs")
        ax.set_xlabel("training episodes")
        ax.set_ylabel("episode EE (kbit/J)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="lower right")
    fig.suptitle("Fig. 4 (ours): EE against training episode (a batched episode of B worlds counts as B)",
                 fontsize=10)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    p = argparse.ArgumentParser(prog="python -m policies.figures", description="Fig. 3 and 4 as PNG.")
    p.add_argument("dir", type=Path, help="a sweep folder (results.json)")
    p.add_argument("--checkpoints", type=Path, default=Path(str(resources.files("policies").joinpath("checkpoints"))),
                   help="folder of policy files and their *_metrics.csv (default: the shipped ones)")
    p.add_argument("--out", type=Path, help="where the PNGs go (default: DIR)")
    args = p.parse_args(argv)
    results_path = args.dir / "results.json"
    if not results_path.is_file():
        print(f"figures: no results.json in {args.dir}; run python -m policies.sweep --out {args.dir} first",
              file=sys.stderr)
        return 2
    out = args.out or args.dir
    out.mkdir(parents=True, exist_ok=True)
    log.info("wrote %s", fig3(json.loads(results_path.read_text()), out / "fig3.png"))
    curves = training_curves(args.checkpoints)
    if not curves:
        log.info("note: no training curves in %s", args.checkpoints)
    log.info("wrote %s", fig4(curves, out / "fig4.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
