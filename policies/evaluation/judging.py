"""What makes two evaluations comparable, shared by the engine, ``uav-eval``, the grid and the fleet's world check:
the spec a policy observes and moves through in a scenario (refused where the scenario reaches outside its training
bounds) and the 95 % interval of a mean.
"""

from __future__ import annotations

from typing import Any

from sim_bridge.world import Scenario

from ..checkpoint import CheckpointError
from ..mdp import AgentSpec

__all__ = ["policy_spec", "t975"]

# Student t quantiles t(0.975, df) for df 1..29; the normal's 1.96 beyond (within 2 % from df 30).
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
         2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045)


def t975(df: int) -> float:
    """t(0.975, df): a mean's 95 % interval is +- t975(n - 1) standard errors (uav-eval and the sweep alike)."""
    return _T975[df - 1] if 1 <= df <= len(_T975) else 1.96


def policy_spec(policy: Any, scenario: Scenario) -> AgentSpec:
    """The spec ``policy`` observes and acts through in ``scenario``: its own if it has one, else the scenario's.

    Raises :class:`CheckpointError` when the scenario's UAV bounds reach outside the policy's, naming each side and
    the ``--set`` that would fit it.
    """
    spec = getattr(policy, "spec", None)
    if spec is None:
        return AgentSpec.from_scenario(scenario)
    u, outside, fixes = scenario.uav, [], []
    for axis in ("x", "y", "h"):
        lo, hi = getattr(u, f"{axis}_min_m"), getattr(u, f"{axis}_max_m")
        own_lo, own_hi = getattr(spec, f"{axis}_min_m"), getattr(spec, f"{axis}_max_m")
        if lo < own_lo:
            fixes.append(f"--set uav.{axis}_min_m={own_lo:g}")
        if hi > own_hi:
            fixes.append(f"--set uav.{axis}_max_m={own_hi:g}")
        if lo < own_lo or hi > own_hi:
            outside.append(f"{axis} {lo:g}..{hi:g} m (policy: {own_lo:g}..{own_hi:g} m)")
    if outside:
        raise CheckpointError(
            f"the scenario lets UAVs reach positions outside the bounds the policy was trained in: "
            f"{'; '.join(outside)}; its observations cannot represent them. Evaluate it in bounds within its own, "
            f"e.g. {' '.join(fixes)}")
    return spec
