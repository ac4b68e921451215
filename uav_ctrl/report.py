"""What an agent tells about itself: its summary (the launcher's table and ``--summary FILE`` read it)."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from .options import AgentOptions
from .steps import StepLoop
from .vehicle import Vehicle

__all__ = ["agent_summary", "latency_quantiles_ms", "write_summary_file"]


def agent_summary(vehicle: Vehicle, steps: StepLoop, counters: Counter, opts: AgentOptions,
                  agent_index: int | None, control: str) -> dict[str, Any]:
    """The counters, the decision latency, the vehicle's view and the bus's and link's counters, as one record."""
    lat = np.array(steps.latencies_ms) if steps.latencies_ms else None
    p50, p99 = latency_quantiles_ms(lat) if lat is not None else (None, None)
    c, policy, bus = counters, steps.policy, steps.bus
    return {
        "sysid": vehicle.t.sysid, "agent_index": agent_index,
        "policy": str(policy.path if policy else opts.policy_path),
        "decisions": c["decisions"], "missed": c["missed"], "slow_decisions": c["slow_decisions"],
        "mode": vehicle.t.mode, "fleet": opts.fleet,
        "hover_fallbacks": c["hover_fallbacks"], "reconnects": c["reconnects"], "startups": c["startups"],
        "reboots": c["reboots"], "guest_periods": c["guest_periods"], "swaps": c["swaps"],
        "swaps_refused": c["swaps_refused"], "keepalive_targets": c["keepalive_targets"],
        "energy_estimated": c["energy_estimated"], "clock_rate": round(steps.clock_rate, 3),
        "neighbour_waits_timed_out": c["neighbour_waits_timed_out"], "connect_refused": c["connect_refused"],
        "control": control, "vehicle": _vehicle_view(vehicle),
        "neighbours": len(bus.table.all_fresh()) if bus is not None else None,
        "latency_ms": None if lat is None else {
            "p50": p50, "p99": p99, "max": float(lat.max()),
            "n": int(lat.size)},
        "bus": dict(bus.counters) | {f"rx_{k}": v for k, v in bus.table.counters.items()} if bus is not None else {},
        "link": dict(vehicle.link.counters),
    }


def latency_quantiles_ms(latencies_ms: np.ndarray) -> tuple[float, float]:
    """(p50, p99) of the decision latencies, numpy's percentiles. Both in one call: the summary is written every
    second, and np.percentile's setup costs more than its sort."""
    p50, p99 = np.percentile(latencies_ms, [50, 99]).tolist()
    return p50, p99


# np.percentile's first call imports numpy.ma (17 ms of CPU here): paid at start-up, not at the first summary after
# the first world step, when every agent of a fleet pays it at once (50 agents: a second of CPU that starved uav-sim,
# and every vehicle's target of the next step came late).
latency_quantiles_ms(np.zeros(1))


def _vehicle_view(vehicle: Vehicle) -> dict[str, Any]:
    t = vehicle.t
    return {"mode": t.mode, "armed": t.armed,
            "pos_m": None if t.pos_m is None else [round(float(x), 2) for x in t.pos_m],
            "battery_pct": t.battery_pct, "power_w": round(t.power_w, 2)}


def write_summary_file(path: Path, summary: dict[str, Any]) -> None:
    """``summary`` as JSON at ``path``, replaced whole (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    tmp.replace(path)
