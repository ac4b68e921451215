"""The run folder's pictures, drawn from parsed record rows (the simulator's ``record.jsonl``).

Every function takes the rows (dicts as the record writes them, see :mod:`uav_ctrl.fleet.summary`) and a file path,
and draws with matplotlib's object API on an Agg canvas: no pyplot, no global backend, no display needed.
Frames: the area's x points north and y east, so maps put east (y) across and north (x) up.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["split_users", "plot_top_view", "plot_3d", "plot_ee_outage", "write_plots", "PLOT_FILES"]

PLOT_FILES = {"top": "trajectories_top.png", "3d": "trajectories_3d.png", "ee_outage": "ee_outage.png"}

# The record rounds user positions to 0.1 m; a user that never moves more than this is static.
_STATIC_TOLERANCE_M = 0.05 + 1e-9
_DPI = 110


def _tracks(rows: Sequence[dict[str, Any]]) -> dict[int, np.ndarray]:
    """``{sysid: [T, 3] (x_m, y_m, h_m)}``: each vehicle's positions, in row order."""
    points: dict[int, list[tuple[float, float, float]]] = {}
    for row in rows:
        for v in row.get("vehicles", []):
            points.setdefault(int(v["sysid"]), []).append((v["x_m"], v["y_m"], v["h_m"]))
    return {s: np.asarray(p, dtype=float) for s, p in sorted(points.items())}


def _away(rows: Sequence[dict[str, Any]]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """``{sysid: (steps [T], away [T] bool)}``: where each vehicle was out of GUIDED (BRAKE, LOITER, LAND, ...),
    row by row as :func:`_tracks` lists them (a row without a mode counts as GUIDED)."""
    out: dict[int, tuple[list[int], list[bool]]] = {}
    for k, row in enumerate(rows):
        for v in row.get("vehicles", []):
            steps, away = out.setdefault(int(v["sysid"]), ([], []))
            steps.append(int(row.get("step", k)))
            away.append(v.get("mode", "GUIDED") != "GUIDED")
    return {s: (np.asarray(t), np.asarray(a, dtype=bool)) for s, (t, a) in sorted(out.items())}


def _shade(ax, steps: np.ndarray, away: np.ndarray, **style) -> None:
    """Grey bands over the runs of ``steps`` where ``away`` holds."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], away.astype(int), [0]])))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(steps[start] - 0.5, steps[stop - 1] + 0.5, **style)


def _users(rows: Sequence[dict[str, Any]]) -> np.ndarray | None:
    """``[T, U, 2]`` (x_m, y_m) of the users over the rows that carry them, or None when none does."""
    frames = [(r["users"]["x_m"], r["users"]["y_m"]) for r in rows if isinstance(r.get("users"), dict)]
    if not frames or len({len(x) for x, _ in frames}) != 1:
        return None
    return np.asarray(frames, dtype=float).transpose(0, 2, 1)


def split_users(rows: Sequence[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the static and of the mobile users: static ones never move across the rows."""
    users = _users(rows)
    if users is None:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    moved_m = np.abs(users - users[:1]).max(axis=(0, 2))
    return np.flatnonzero(moved_m <= _STATIC_TOLERANCE_M), np.flatnonzero(moved_m > _STATIC_TOLERANCE_M)


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI)
    return path


def plot_top_view(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Left, the area from above: where the walking users went (a density over the whole run) and where they ended,
    the static users, each UAV's track with the steps it flew out of GUIDED marked. Right, each UAV's altitude over
    the run, those steps shaded."""
    fig = Figure(figsize=(12.5, 6.2), layout="constrained")
    ax, ax_h = fig.subplots(1, 2, width_ratios=(1.25, 1))
    users = _users(rows)
    if users is not None:
        static, mobile = split_users(rows)
        if len(mobile):
            ax.hexbin(users[:, mobile, 1].ravel(), users[:, mobile, 0].ravel(), gridsize=30, cmap="Greys",
                      mincnt=1, alpha=0.45, linewidths=0)
            ax.scatter(users[-1, mobile, 1], users[-1, mobile, 0], s=7, facecolor="none", edgecolor="dimgray",
                       lw=0.6, label=f"walking users ({len(mobile)}): at the end; shade: where they went")
        if len(static):
            ax.scatter(users[0, static, 1], users[0, static, 0], s=5, color="black",
                       label=f"static users ({len(static)})")
    away_of = _away(rows)
    marked = False
    for sysid, track in _tracks(rows).items():
        line, = ax.plot(track[:, 1], track[:, 0], lw=1.6, label=f"UAV {sysid}")
        color = line.get_color()
        ax.scatter(track[0, 1], track[0, 0], marker="o", s=30, color=color)
        ax.scatter(track[-1, 1], track[-1, 0], marker="^", s=50, color=color, edgecolor="black")
        steps, away = away_of.get(sysid, (np.arange(len(track)), np.zeros(len(track), bool)))
        if away.any():
            ax.scatter(track[away, 1], track[away, 0], marker="x", s=22, color="tab:red", lw=1.0,
                       label=None if marked else "out of GUIDED (BRAKE, ...): not its agent's")
            marked = True
        ax_h.plot(steps, track[:, 2], lw=1.4, color=color, label=f"UAV {sysid}")
        _shade(ax_h, steps, away, color=color, alpha=0.15, lw=0)
    ax.set_xlabel("east y (m)")
    ax.set_ylabel("north x (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("From above (o start, ^ end)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), fontsize="small", ncol=3, frameon=False)
    ax_h.set_xlabel("world step")
    ax_h.set_ylabel("altitude h (m)")
    ax_h.set_title("Altitude (bands: out of GUIDED)")
    ax_h.grid(alpha=0.3)
    return _save(fig, Path(path))


def plot_3d(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Trajectories in 3-D: east, north and altitude."""
    fig = Figure(figsize=(7, 6), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    for sysid, track in _tracks(rows).items():
        line, = ax.plot(track[:, 1], track[:, 0], track[:, 2], lw=1.5, label=f"UAV {sysid}")
        ax.scatter(track[0, 1], track[0, 0], track[0, 2], marker="o", s=20, color=line.get_color())
        ax.scatter(track[-1, 1], track[-1, 0], track[-1, 2], marker="^", s=30, color=line.get_color())
    ax.set_xlabel("east y (m)")
    ax.set_ylabel("north x (m)")
    ax.set_zlabel("altitude h (m)")
    ax.set_title("UAV trajectories (o start, ^ end)")
    ax.legend(loc="upper left", fontsize="small")
    return _save(fig, Path(path))


def plot_ee_outage(rows: Sequence[dict[str, Any]], path: str | Path,
                   baselines: dict[str, Any] | None = None) -> Path:
    """Energy efficiency per step and so far (total bits / total joules), and outage, over the episode; with
    ``baselines`` (``policies.fleet_queries.same_world``'s: per name, rows of ``step``, ``bits``, ``energy_j``,
    ``outage``), the
    baselines' EE so far and outage in the same world beside the fleet's."""
    steps = [r for r in rows if r.get("step", 0) >= 1]
    step = np.array([r["step"] for r in steps], dtype=float)
    bits = np.array([r["bits"] for r in steps], dtype=float)
    energy_j = np.array([r["energy_j"] for r in steps], dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ee_step = np.where(energy_j > 0, bits / energy_j, np.nan)
        ee_so_far = np.where(np.cumsum(energy_j) > 0, np.cumsum(bits) / np.cumsum(energy_j), np.nan)
    fig = Figure(figsize=(8, 5.5), layout="constrained")
    ax_ee, ax_out = fig.subplots(2, 1, sharex=True)
    ax_ee.plot(step, ee_step / 1e6, lw=0.8, alpha=0.6, label="per step")
    ax_ee.plot(step, ee_so_far / 1e6, lw=1.8, label="so far (total bits / total J)")
    ax_ee.set_ylabel("EE (Mbit/J)")
    ax_out.plot(step, [100.0 * r["outage"] for r in steps], color="tab:red", lw=1.0, label="fleet")
    for (name, base), style in zip((baselines or {}).items(), ("--", ":"), strict=False):
        b_rows = [r for r in base.get("steps", []) if r["step"] <= (step[-1] if len(step) else 0)]
        if not b_rows:
            continue
        b_step = np.array([r["step"] for r in b_rows], dtype=float)
        b_bits, b_energy = (np.cumsum([r[k] for r in b_rows]) for k in ("bits", "energy_j"))
        ax_ee.plot(b_step, b_bits / b_energy / 1e6, style, color="black", lw=1.2,
                   label=f"{name}, same world: so far")
        ax_out.plot(b_step, [100.0 * r["outage"] for r in b_rows], style, color="black", lw=0.9,
                    label=f"{name}, same world")
    if baselines:
        ax_out.legend(fontsize="small")
    lost = np.array([any(v.get("mode", "GUIDED") != "GUIDED" for v in r.get("vehicles", [])) for r in steps], bool)
    if lost.any():
        for axis in (ax_ee, ax_out):
            _shade(axis, step, lost, color="tab:gray", alpha=0.2, lw=0)
        ax_ee.plot([], [], color="tab:gray", alpha=0.4, lw=6, label="a vehicle out of GUIDED")
    ax_ee.legend(fontsize="small")
    ax_out.set_ylabel("outage (%)")
    ax_out.set_xlabel("episode step")
    ax_out.set_ylim(0, 100)
    fig.suptitle("Fleet energy efficiency and outage")
    return _save(fig, Path(path))


def write_plots(rows: Sequence[dict[str, Any]], folder: str | Path,
                baselines: dict[str, Any] | None = None) -> dict[str, Path]:
    """All three pictures into ``folder`` (names in :data:`PLOT_FILES`); the EE plot needs record rows."""
    folder = Path(folder)
    out = {"top": plot_top_view(rows, folder / PLOT_FILES["top"]), "3d": plot_3d(rows, folder / PLOT_FILES["3d"])}
    if any("bits" in r for r in rows):
        out["ee_outage"] = plot_ee_outage(rows, folder / PLOT_FILES["ee_outage"], baselines)
    return out
