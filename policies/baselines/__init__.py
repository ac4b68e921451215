"""Baseline fleet policies over the batched interface: ``act(obs [B, N, 5]) -> actions [B, N]``, one module each.

A policy is any object with ``act(obs)``. Every baseline here is decentralised: agent j's action is a rule on its
own observation ``obs[..., j, :]`` (and its index j), so each can fly on a drone as well as in the evaluation.
Baselines that need metres (the grid's cells and altitude) take the :class:`~policies.mdp.AgentSpec` the
observations are normalised with; the default is the default scenario's.
"""

from __future__ import annotations

from typing import Any

from ..mdp import AgentSpec
from .climb import ClimbPolicy
from .grid import GridPolicy, grid_shape
from .hover import HoverPolicy
from .random import RandomPolicy

__all__ = ["BASELINES", "ClimbPolicy", "GridPolicy", "HoverPolicy", "RandomPolicy", "grid_shape", "make_baseline"]

BASELINES = {"random": RandomPolicy, "hover": HoverPolicy, "climb": ClimbPolicy, "grid": GridPolicy}


def make_baseline(name: str, seed: int | None = None, spec: AgentSpec | None = None, **options: Any):
    """The baseline ``name`` (one of :data:`BASELINES`); ``spec`` and ``options`` go to those that take them."""
    try:
        cls = BASELINES[name]
    except KeyError:
        raise ValueError(f"unknown baseline {name!r}; choose from {', '.join(BASELINES)}") from None
    if cls is GridPolicy:
        return GridPolicy(spec=spec, **options)
    if options:
        raise ValueError(f"baseline {name!r} takes no options, got {sorted(options)}")
    return cls(seed)

# Baselines that read the world, not only observations (evaluation only: uav-eval and policies.evaluation.grid give them
# the environment through bind(env) / act(obs, env)); kept out of BASELINES, whose members act on observations.
from .kmeans import KMeansPolicy  # noqa: E402

WORLD_BASELINES = {"kmeans": KMeansPolicy}
__all__ += ["KMeansPolicy", "WORLD_BASELINES"]
