"""The run folder that ``uav-fleet up`` leaves: ``summary.json`` (the fleet's figures over the episode, each
agent's entry, how the run went and what is missing), the plots, the same-world baselines and the last lines on
stdout. It reads what the processes wrote (the record, the decision logs, the agents' summaries) and never fails
the run for a picture."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path
from typing import Any, Protocol

from ..bus.url import redact_url
from .children import Child
from .jsonl import read_json, read_jsonl
from .plan import FleetPlan
from .summary import (
    FLEET_FIGURES,
    agent_entry,
    command_report,
    decision_rows,
    episode_rows,
    fleet_figures,
    late_targets,
)


class FinishedRun(Protocol):
    """What the run folder is written from: a :class:`~uav_ctrl.fleet.run.FleetRun` once its children stopped."""

    plan: FleetPlan
    root: Path
    logs: Path
    tlog_dir: Path
    record_path: Path
    env: dict[str, str]
    agents: list[Child]
    broker: Any
    bus_url: str
    bus_key: Path | None
    addresses: list[str]
    base_port: int | None

    @property
    def children(self) -> list[Child]: ...

    def decision_log(self, j: int) -> Path: ...

    def agent_summary(self, j: int) -> Path: ...

__all__ = ["report", "write_outputs"]

log = logging.getLogger("uav-fleet")

BASELINES_TIMEOUT_S = 120.0     # wall s for the random and grid baselines of the same world


def write_outputs(run: FinishedRun, outcome: str, failure: str | None, started: str, wall_s: float) -> dict[str, Any]:
    """Write ``summary.json`` (atomically), the plots and ``baselines.json``; returns the summary. ``outcome``
    becomes ``degraded`` when a completed run had a vehicle that was not commanded at every step."""
    plan = run.plan
    missing: list[str] = []
    rows, fleet, bad_rows, total_rows = _record_figures(run, missing)
    logs = [read_jsonl(run.decision_log(j))[0] for j in range(plan.uavs)]
    late = late_targets(rows, plan.target_steps) if plan.has_record else None
    fleet["late_targets"] = None if late is None else sum(late.values())
    if late is None:
        missing.append("fleet.late_targets (only uav-sim sees when a target arrives; an autopilot does not say)")
    agents, commands = _agent_entries(run, logs, rows, late)
    # Completed means every agent commanded its vehicle through the whole episode; anything less is degraded.
    degraded = [c for c in commands if c["steps_not_commanded"]]
    if outcome == "completed" and degraded:
        outcome = "degraded"
    if outcome != "degraded":
        degraded = []  # a failed or interrupted run says why on its own
    baselines = _baselines(run, fleet, missing)
    plots = _plots(run, rows if plan.has_record else decision_rows(logs), baselines, missing)
    summary = {
        "fleet": fleet,
        "agents": agents,
        "run": _run_entry(run, outcome, failure, started, wall_s),
        "not_commanded": degraded,
        "record": ({"file": run.record_path.name, "rows": total_rows, "unreadable_lines": bad_rows}
                   if plan.has_record else None),
        "plots": plots,
        "tlogs": _tlogs(run, missing),
        "missing": missing,
    }
    tmp = run.root / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    tmp.replace(run.root / "summary.json")
    return summary


def _record_figures(run: FinishedRun, missing: list[str]) -> tuple[list[dict[str, Any]], dict[str, Any], int, int]:
    """``(episode rows, fleet figures, unreadable lines, rows read)`` of the record; without one, null figures,
    each listed in ``missing`` with the plots that need a record."""
    from .plots import PLOT_FILES

    plan = run.plan
    if not plan.has_record:
        missing += [f"fleet.{k}" for k in FLEET_FIGURES]
        missing += [f"plots/{PLOT_FILES['ee_outage']}", f"users in plots/{PLOT_FILES['top']}"]
        return [], dict.fromkeys(FLEET_FIGURES), 0, 0
    all_rows, bad_rows = read_jsonl(run.record_path)
    rows = episode_rows(all_rows, plan.target_steps)
    fleet = fleet_figures(rows, plan.target_steps)
    if rows and not any(isinstance(r.get("users"), dict) for r in rows):
        missing.append("users in plots/trajectories_top.png (the record has no user positions)")
    missing += [f"fleet.{k}" for k in ("ee_bpj", "outage") if fleet[k] is None]
    return rows, fleet, bad_rows, len(all_rows)


def _agent_entries(run: FinishedRun, logs: list[list[dict[str, Any]]], rows: list[dict[str, Any]],
                   late: dict[int, int] | None) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Per agent its ``summary.json`` entry and its command report (the steps it did not command, and why)."""
    plan = run.plan
    agents, commands = [], []
    for j in range(plan.uavs):
        child = run.agents[j] if j < len(run.agents) else None
        decisions = [line for line in logs[j] if line.get("type") == "decision"]
        sysid = decisions[-1].get("sysid") if decisions else (j + 1 if plan.vehicles is None else None)
        files = {"decision_log": str(run.decision_log(j).relative_to(run.root)),
                 "summary": str(run.agent_summary(j).relative_to(run.root)),
                 "log": str((run.logs / f"agent-{j + 1}.log").relative_to(run.root))}
        own = read_json(run.agent_summary(j))
        entry = agent_entry(j, sysid, own, len(decisions), child.exit_code if child else None, files)
        entry["late_targets"] = None if late is None else late.get(sysid, 0)
        report = command_report(j, sysid, logs[j], plan.target_steps, rows, own)
        entry["steps_not_commanded"] = report["steps_not_commanded"]
        agents.append(entry)
        commands.append(report)
    return agents, commands


def _baselines(run: FinishedRun, fleet: dict[str, Any], missing: list[str]) -> dict[str, Any] | None:
    """With uav-sim, the same world's baselines (``fleet.baselines``: their EE and the fleet's ratio to each)."""
    plan = run.plan
    baselines = _same_world_baselines(run) if plan.builtin and fleet["steps"] else None
    fleet["baselines"] = None if baselines is None else {
        name: {"ee_bpj": b["ee_bpj"], "x_fleet": (fleet["ee_bpj"] / b["ee_bpj"]
                                                   if fleet["ee_bpj"] and b["ee_bpj"] else None)}
        for name, b in baselines.items()}
    if baselines is None and plan.builtin:
        missing.append("fleet.baselines (the random and grid baselines of the same world did not run)")
    return baselines


def _plots(run: FinishedRun, plot_rows: list[dict[str, Any]], baselines: dict[str, Any] | None,
           missing: list[str]) -> list[str]:
    """The plots drawn (paths in the run folder); each one not drawn is listed in ``missing``."""
    from .plots import PLOT_FILES, write_plots

    plots: list[str] = []
    if plot_rows:
        try:
            plots = [str(p.relative_to(run.root))
                     for p in write_plots(plot_rows, run.root / "plots", baselines).values()]
        except Exception as exc:  # a failed picture must not cost the summary
            log.error("plots failed: %s: %s", type(exc).__name__, exc)
    for name, file in PLOT_FILES.items():
        shown = f"plots/{file}"
        if shown not in plots and shown not in missing and (name != "ee_outage" or run.plan.has_record):
            missing.append(shown)
    return plots


def _run_entry(run: FinishedRun, outcome: str, failure: str | None, started: str, wall_s: float) -> dict[str, Any]:
    """``summary.json``'s ``run``: what was flown, how, by which processes, and how it ended."""
    plan = run.plan
    return {
        "uavs": plan.uavs, "duration_s": plan.duration_s, "dt_s": plan.dt_s, "steps": plan.target_steps,
        "speedup": plan.speedup if plan.vehicles is None else None,
        "lockstep": plan.lockstep if plan.vehicles is None else None,
        "fleet": plan.fleet,
        "bus": redact_url(run.bus_url) + (" (private mosquitto)" if run.broker else ""),
        "bus_key": str(plan.bus_key) if plan.bus_key else ("bus.key (generated for this run)"
                                                           if run.bus_key else None),
        "signing_key": str(plan.signing_key) if plan.signing_key else None,
        "policy": str(plan.policy), "seed": plan.seed if plan.has_record else None,
        "sitl": str(plan.sitl) if plan.sitl else None,
        "sitl_defaults": [str(p) for p in plan.sitl_defaults] if plan.sitl else None,
        "payload": plan.payload,
        "vehicles": run.addresses, "base_port": run.base_port,
        "started": started, "wall_s": round(wall_s, 3), "outcome": outcome, "failure": failure,
        "exit_codes": {c.name: c.exit_code for c in run.children},
        "processes": [{"name": c.name, "pid": c.pid, "exit_code": c.exit_code, "argv": c.shown_argv(),
                       "log": str(c.log_path.relative_to(run.root))} for c in run.children],
        "notes": plan.notes,
    }


def _tlogs(run: FinishedRun, missing: list[str]) -> list[str] | None:
    """uav-sim's tlogs in the run folder (relative paths), the absent ones added to ``missing``; None without
    uav-sim (an autopilot keeps its own logs)."""
    if not run.plan.builtin:
        return None
    found = []
    for sysid in range(1, run.plan.uavs + 1):
        path = (run.tlog_dir / f"vehicle-{sysid}.tlog").relative_to(run.root)
        (found if (run.root / path).is_file() else missing).append(str(path))
    return found


def _same_world_baselines(run: FinishedRun) -> dict[str, Any] | None:
    """The random and grid baselines run step for step in the world uav-sim flew
    (``policies.fleet_queries.same_world``, a process: this launcher never imports the simulator), as
    ``baselines.json``; None if that failed."""
    plan = run.plan
    out = run.root / "baselines.json"
    scenario = run.root / "scenario.yaml"
    argv = [sys.executable, "-m", "policies.fleet_queries.same_world", "--seed", str(plan.seed), "--steps",
            str(plan.target_steps), "--json", str(out)] + (["--scenario", str(scenario)] if scenario.is_file()
                                                           else [])
    try:
        done = subprocess.run(argv, env=run.env, capture_output=True, text=True, timeout=BASELINES_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        log.error("the same-world baselines took over %.0f s; left out", BASELINES_TIMEOUT_S)
        return None
    if done.returncode != 0:
        log.error("the same-world baselines failed: %s", done.stderr.strip().splitlines()[-1:] or done.returncode)
        return None
    return read_json(out)


def report(summary: dict[str, Any], target_steps: int, out: Path) -> None:
    """The run's last lines on stdout: outcome, figures, decisions, and each vehicle that was not commanded."""
    fleet, run = summary["fleet"], summary["run"]
    decisions = ",".join(str(a["decisions"]) for a in summary["agents"])
    missed = ",".join("-" if a.get("missed") is None else str(a["missed"]) for a in summary["agents"])
    if fleet["steps"] is not None:
        ee = "-" if fleet["ee_bpj"] is None else f"{fleet['ee_bpj'] / 1e6:.3f} Mbit/J"
        outage = "-" if fleet["outage"] is None else f"{fleet['outage']:.1%}"
        figures = f"{fleet['steps']} steps, EE {ee}, outage {outage}, energy {fleet['energy_j'] / 1e3:.1f} kJ"
        base = fleet.get("baselines") or {}
        if base and all(b["ee_bpj"] for b in base.values()):
            figures += " (same world: " + ", ".join(f"{name} {b['ee_bpj'] / 1e6:.3f}" for name, b in base.items()) \
                       + " Mbit/J)"
    else:
        figures = "no simulator record"
    late = "" if fleet.get("late_targets") is None else f"; late targets {fleet['late_targets']}"
    print(f"uav-fleet: {run['outcome']} after {run['wall_s']:.0f} s: {figures}; decisions {decisions}; "
          f"missed {missed}{late}", flush=True)
    for c in summary["not_commanded"]:
        why = "; ".join(c.get("why", []))
        print(f"uav-fleet: vehicle {c['sysid']} (agent {c['agent_index'] + 1}) was not commanded for "
              f"{c['steps_not_commanded']} of {target_steps} steps"
              + (f" from step {c['first_not_commanded']}" if c["first_not_commanded"] is not None else "")
              + f", final mode {c['final_mode'] or '?'}: {why}", flush=True)
    print(f"uav-fleet: run folder {out}", flush=True)
