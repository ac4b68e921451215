"""What a fleet run achieved, from the simulator's record and the agents' own summaries (``summary.json``).

Fleet figures follow the training environment's episode metrics: the record's step 0 is the release (the world as
the agents found it), so the episode is the rows with step >= 1; energy efficiency is total bits over total
propulsion joules of those rows (not a mean of per-step ratios) and outage the mean of the per-step outage.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from typing import Any

__all__ = ["FLEET_FIGURES", "episode_rows", "fleet_figures", "decision_rows", "agent_entry", "command_report",
           "late_targets"]

FLEET_FIGURES = ("ee_bpj", "outage", "energy_j", "steps", "bits")
# Where a record's energy comes from: uav-sim flies the project's model (docs/model.md); the payload world
# measures the autopilots'.
ENERGY_SOURCES = {
    "model": "uav-sim: the project's rotary-wing propulsion model (Zeng et al. 2019; docs/model.md) of the "
             "simulated flight",
    "battery": "the autopilots' battery telemetry: SYS_STATUS voltage x current integrated over each step "
               "(model_energy_j: the project's rotary-wing model of the same flight, for comparison)",
}


def episode_rows(rows: Iterable[dict[str, Any]], max_step: int | None = None) -> list[dict[str, Any]]:
    """Record rows from the release (step 0) up to ``max_step``, in step order; rows without a step are skipped."""
    kept = [r for r in rows if isinstance(r.get("step"), int) and r["step"] >= 0
            and (max_step is None or r["step"] <= max_step)]
    return sorted(kept, key=lambda r: r["step"])


def fleet_figures(rows: Sequence[dict[str, Any]], max_step: int | None = None) -> dict[str, Any]:
    """``{ee_bpj, outage, energy_j, steps, bits}`` over the rows with 1 <= step <= max_step.

    ``ee_bpj`` and ``outage`` are ``None`` when there is no such row (or no energy spent), rather than a made-up 0.
    """
    steps = [r for r in episode_rows(rows, max_step) if r["step"] >= 1]
    bits = float(sum(r["bits"] for r in steps))
    energy_j = float(sum(r["energy_j"] for r in steps))
    out: dict[str, Any] = {
        "ee_bpj": bits / energy_j if energy_j > 0 else None,
        "outage": sum(r["outage"] for r in steps) / len(steps) if steps else None,
        "energy_j": energy_j,
        "steps": len(steps),
        "bits": bits,
    }
    if any(r.get("energy_source") == "battery" for r in steps):  # the payload world's record (real autopilots)
        model_j = float(sum(r.get("model_energy_j") or 0.0 for r in steps))
        out |= {"energy_source": ENERGY_SOURCES["battery"], "model_energy_j": model_j,
                "model_ee_bpj": bits / model_j if model_j > 0 else None}
    elif steps:
        out["energy_source"] = ENERGY_SOURCES["model"]
    return out


def decision_rows(logs: Sequence[Sequence[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Record-like rows (positions only) from the agents' decision logs, the k-th decision of each agent in row k.

    For vehicles that are already running there is no simulator record; the agents' own view still draws the
    trajectories.
    """
    decisions = [[d for d in lines if d.get("type") == "decision" and isinstance(d.get("pos_m"), list)
                  and len(d["pos_m"]) == 3] for lines in logs]
    rows = []
    for k in range(max((len(d) for d in decisions), default=0)):
        vehicles = [{"sysid": d[k].get("sysid", j + 1), "x_m": d[k]["pos_m"][0], "y_m": d[k]["pos_m"][1],
                     "h_m": d[k]["pos_m"][2]} for j, d in enumerate(decisions) if k < len(d)]
        rows.append({"step": k, "vehicles": vehicles})
    return rows


def agent_entry(index: int, sysid: int | None, summary: dict[str, Any] | None, decision_lines: int,
                exit_code: int | None, files: dict[str, str]) -> dict[str, Any]:
    """One agent's line in ``summary.json``: its own summary when it wrote one, else what its decision log shows."""
    entry: dict[str, Any] = {"agent_index": index, "sysid": sysid, "decisions": decision_lines, "missed": None}
    if summary is not None:
        entry.update(summary)
    entry["decision_log_lines"] = decision_lines
    entry["exit_code"] = exit_code
    entry["files"] = files
    if summary is None:
        entry["missing"] = ["agent summary (the agent did not write it)"]
    return entry


def late_targets(rows: Sequence[dict[str, Any]], max_step: int | None = None) -> dict[int, int] | None:
    """Late position targets per sysid over the episode's steps, as the vehicle saw them: uav-sim's ``target_late``
    (a controlled vehicle whose target for the step came after the step's first physics tick, or never came).
    None for a record without it (the payload world does not see the targets: they go to the autopilot)."""
    steps = [r for r in episode_rows(rows, max_step) if r["step"] >= 1]
    entries = [v for r in steps for v in r.get("vehicles", []) if isinstance(v, dict)]
    if not entries or not all("target_late" in v for v in entries):
        return None
    late: Counter[int] = Counter()
    for v in entries:
        late[int(v["sysid"])] += bool(v["target_late"])
    return {sysid: late[sysid] for sysid in sorted({int(v["sysid"]) for v in entries})}


_WHY_EVENTS = ("guest", "reboot", "silent", "swap_refused", "startup")
MISSED_RUN_STEPS = 3  # world steps in a row without a target from which a vehicle counts as not commanded


def command_report(index: int, sysid: int | None, log_lines: Sequence[dict[str, Any]], target_steps: int,
                   rows: Sequence[dict[str, Any]], summary: dict[str, Any] | None) -> dict[str, Any]:
    """Whether agent ``index`` commanded its vehicle through the whole episode, and if not, what the run shows.

    Commanded means a decision (one position target) at every world step 0 .. target_steps - 1: the target sent
    at step k flies the vehicle through step k + 1. Decisions are matched to world steps by their ``world_step``
    (NAMED_VALUE_INT STEP of uav-sim or the payload world). A decision skipped now and then while the vehicle
    stays in GUIDED (fewer than ``MISSED_RUN_STEPS`` in a row: the vehicle flies on to the last target) is a
    missed step, counted as ``missed``, not lost control; a longer run of steps without a target, or any step
    the record shows the vehicle out of GUIDED, is not commanded. A vehicle that does not tell the step is judged
    by the count of decisions and missed steps. ``why``: the vehicle's modes at those steps (from the record) and
    the agent's events (guest, reboot, silent telemetry, ...).
    """
    decisions = [d for d in log_lines if d.get("type") == "decision"]
    steps = {d["world_step"] for d in decisions if isinstance(d.get("world_step"), int)}
    modes = _modes_of(sysid, rows, target_steps)
    if steps:
        mode_at = dict(modes)
        missing = [k for run in _runs(sorted(set(range(target_steps)) - steps))
                   if len(run) >= MISSED_RUN_STEPS or any(mode_at.get(k + 1, "GUIDED") != "GUIDED" for k in run)
                   for k in run]
        not_commanded, first = len(missing), (missing[0] if missing else None)
    else:  # no world step known: count the decisions (and the steps the agent itself says it missed)
        missed = (summary or {}).get("missed")
        not_commanded = max(0, target_steps - len(decisions) - (missed if isinstance(missed, int) else 0))
        first = None
    final_mode = modes[-1][1] if modes else (summary or {}).get("mode")
    report: dict[str, Any] = {"agent_index": index, "sysid": sysid, "steps_not_commanded": not_commanded,
                              "first_not_commanded": first, "final_mode": final_mode}
    if not_commanded:
        why = []
        missing_set = set(missing) if steps else set()
        away = Counter(mode for step, mode in modes if step in missing_set and mode != "GUIDED")
        why += [f"vehicle in {mode} at {n} of those steps" for mode, n in away.most_common()]
        # Events once the agent had control (before it, start-up is as it should be), or all if it never had.
        first_decision = next((i for i, d in enumerate(log_lines) if d.get("type") == "decision"), 0)
        for line in log_lines[first_decision:]:
            if line.get("type") == "event" and line.get("event") in _WHY_EVENTS and line.get("text") not in why:
                why.append(str(line.get("text")))
        if not why:
            why.append("no decision logged for those steps, and no event saying why (see the agent's log)")
        report["why"] = why[:8]
    return report


def _runs(sorted_steps: Sequence[int]) -> list[list[int]]:
    """Consecutive runs of ``sorted_steps``: [3, 4, 9] -> [[3, 4], [9]]."""
    runs: list[list[int]] = []
    for k in sorted_steps:
        if runs and k == runs[-1][-1] + 1:
            runs[-1].append(k)
        else:
            runs.append([k])
    return runs


def _modes_of(sysid: int | None, rows: Sequence[dict[str, Any]], target_steps: int) -> list[tuple[int, str]]:
    """``(step, mode)`` of vehicle ``sysid`` in the record's episode rows."""
    out = []
    for r in episode_rows(rows, target_steps):
        for v in r.get("vehicles", []):
            if isinstance(v, dict) and v.get("sysid") == sysid and isinstance(v.get("mode"), str):
                out.append((r["step"], v["mode"]))
    return out
