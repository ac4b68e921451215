"""Training configuration of MAD-DDQN: one typed dataclass, the paper's values as defaults, each with its source.

Field docstrings double as the help of ``uav-train``. Sources: "paper" = the letter's section III-B and table I;
"authors' code" = tunjiomoniwa/DMARL; "ours" = this project's choice where both are silent.

The length of an episode is not here: it is the environment's truncation, ``episode.max_steps`` of the scenario,
so that the loop and the environment cannot disagree about it.

Epsilon falls linearly over ``epsilon_decay_fraction`` of the steps planned at a run's *first* start (episodes x
``episode.max_steps``); the trainer records that number of steps in its state and keeps it on every resume. A
resume that grows ``--episodes`` therefore continues the schedule where it stopped (a horizon recomputed from the
new budget would send epsilon back up: 0.21 -> 0.80 for 250 -> 1000 episodes). A fixed number of decay steps
would be continuous too, but with the paper's budget's number a short trial run would hardly stop exploring; the
fraction of the first plan keeps "epsilon falls over the first half of the steps" true for every fresh run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sim_bridge.world.scenario import SETUPS

__all__ = ["EPSILON_SCHEDULES", "REWARDS", "SETUP_NAMES", "TrainConfig"]


def _doc(text: str, **kw: Any) -> Any:
    return field(metadata={"doc": text}, **kw)


def _typed(name: str, kind: Any, value: Any) -> Any:
    """``value`` as the field's type (``int``, ``float``, ``str`` or ``tuple[int, ...]``), or a ValueError naming it."""
    kind = str(kind)
    try:
        if kind == "int":
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError
            return int(value)
        if kind == "float":
            if isinstance(value, bool):
                raise ValueError
            result = float(value)
            if result != result or result in (float("inf"), float("-inf")):
                raise ValueError
            return result
        if kind == "str":
            if not isinstance(value, str):
                raise ValueError
            return value
        if kind.startswith("tuple"):
            items = value.split(",") if isinstance(value, str) else list(value)
            return tuple(_typed(name, "int", v) for v in items)
    except (TypeError, ValueError):
        wanted = {"int": "an integer", "float": "a finite number", "str": "a word"}.get(kind, "integers, e.g. 128,64")
        raise ValueError(f"training configuration {name}={value!r}: {name} takes {wanted}") from None
    return value


REWARDS = ("letter", "fleet_ee_difference")
SETUP_NAMES = tuple(SETUPS)  # the set-ups of SPEC.md; their world part is sim_bridge.world.scenario.SETUPS
EPSILON_SCHEDULES = ("linear", "per_episode")


@dataclass(frozen=True)
class TrainConfig:
    recipe: str = _doc("the named recipe these values came from (policies.training.recipes); recorded in the "
                       "checkpoint",
                       default="letter")
    setup: str = _doc("the set-up (docs/model.md) these values and the scenario come from: letter or authors "
                      "(policies.training.setups); recorded in the checkpoint", default="letter")
    reward: str = _doc("letter: eq. 10-11 of the letter; fleet_ee_difference: the difference reward of the fleet's "
                       "EE, D_j = G(z) - G(z without j) (policies.rewards)", default="letter")
    reward_scale_bpj: float = _doc("fleet_ee_difference is divided by this (bit/J) so that rewards are about 1 "
                                   "(a UAV's share of the fleet's EE is of the order of 1 Mbit/J; ours)",
                                   default=1e6)
    energy_level_weight: float = _doc("w of an extra reward term -w (e_j - e_hover) / e_hover: the step's energy "
                                      "against a hover step's (0: none, the letter's; ours)", default=0.0)
    neighbour_slots: int = _doc("neighbours in the observation (nearest first, from what the bus carries: position "
                                "and users served); 0 is the letter's observation (policies.mdp)", default=0)
    n_worlds: int = _doc("worlds stepped together (BatchedFleetEnv); each step stores one transition per agent and "
                         "world, and learns once (paper: 1)", default=1)
    hidden_sizes: tuple[int, ...] = _doc("hidden layer widths, ReLU (paper: 5-128-64-7)", default=(128, 64))
    learning_rate: float = _doc("RMSprop learning rate (paper, table I)", default=1e-4)
    rmsprop_alpha: float = _doc("RMSprop smoothing constant (PyTorch default, as the paper's PyTorch 1.8.1)",
                                default=0.99)
    rmsprop_eps: float = _doc("RMSprop epsilon (PyTorch default)", default=1e-8)
    gamma: float = _doc("discount factor (paper, table I)", default=0.95)
    replay_capacity: int = _doc("replay memory size per agent (paper, table I)", default=10_000)
    batch_size: int = _doc("mini-batch size (paper, table I)", default=1024)
    learn_every: int = _doc("environment steps per learning step, once the memory holds a batch (paper)",
                            default=1)
    target_update_every: int = _doc(
        "learning steps between copies of the online network to the target (paper: 100; authors' code: 1000)",
        default=100,
    )
    epsilon_start: float = _doc("initial exploration rate (paper)", default=1.0)
    epsilon_end: float = _doc("final exploration rate (paper)", default=0.01)
    epsilon_schedule: str = _doc(
        "linear: epsilon falls linearly per step over epsilon_decay_fraction of the planned steps (paper); "
        "per_episode: it falls once per episode by epsilon_start / (episodes + 1), down to epsilon_end (authors' "
        "code)", default="linear")
    epsilon_decay_fraction: float = _doc(
        "share of the training steps planned at the first start over which epsilon falls linearly, then stays at "
        "epsilon_end; kept when a resume adds episodes (the paper says linearly, not over how long; ours)",
        default=0.5,
    )
    episodes: int = _doc("training episodes (paper, table I)", default=250)
    seed: int = _doc("seed of the networks, and (through independent streams) of exploration, replay sampling and "
                     "the episodes' worlds", default=0)
    validate_every: int = _doc("episodes between snapshots evaluated frozen and greedy on the validation worlds "
                               "(model selection; ours)", default=10)
    validation_worlds: int = _doc("validation worlds, run together for episode.max_steps steps (ours)", default=16)
    validation_seed: int = _doc("seed of the validation worlds: uav-eval's world stream of this seed, which no "
                                "training episode draws from (ours)", default=90_210)

    def __post_init__(self) -> None:
        """The one validation path, whatever built the config (defaults, a recipe, ``--config``, a saved state):
        each value is converted to its field's type, then checked against what is allowed, naming both."""
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _typed(f.name, f.type, getattr(self, f.name)))
        r = self.replay_capacity
        checks = {
            "hidden_sizes": (len(self.hidden_sizes) >= 1 and all(h >= 1 for h in self.hidden_sizes),
                             "one or more widths of at least 1, e.g. 128,64"),
            "learning_rate": (self.learning_rate >= 0, "a number >= 0"),
            "gamma": (0 <= self.gamma <= 1, "a number in [0, 1]"),
            "replay_capacity": (r >= 1, "an integer >= 1"),
            "batch_size": (1 <= self.batch_size <= r, f"an integer in 1..replay_capacity ({r})"),
            "learn_every": (self.learn_every >= 1, "an integer >= 1"),
            "target_update_every": (self.target_update_every >= 1, "an integer >= 1"),
            "epsilon_start": (0 <= self.epsilon_end <= self.epsilon_start <= 1,
                              "0 <= epsilon_end <= epsilon_start <= 1"),
            "epsilon_decay_fraction": (0 <= self.epsilon_decay_fraction <= 1, "a number in [0, 1]"),
            "episodes": (self.episodes >= 1, "an integer >= 1"),
            "seed": (self.seed >= 0, "an integer >= 0"),
            "reward": (self.reward in REWARDS, " or ".join(REWARDS)),
            "setup": (self.setup in SETUP_NAMES, " or ".join(SETUP_NAMES)),
            "epsilon_schedule": (self.epsilon_schedule in EPSILON_SCHEDULES, " or ".join(EPSILON_SCHEDULES)),
            "reward_scale_bpj": (self.reward_scale_bpj > 0, "a number > 0"),
            "n_worlds": (self.n_worlds >= 1, "an integer >= 1"),
            "neighbour_slots": (self.neighbour_slots >= 0, "an integer >= 0"),
            "validate_every": (self.validate_every >= 1, "an integer >= 1"),
            "validation_worlds": (self.validation_worlds >= 1, "an integer >= 1"),
            "validation_seed": (self.validation_seed >= 0, "an integer >= 0"),
        }
        bad = [f"{name}={getattr(self, name)!r} (allowed: {allowed})" for name, (ok, allowed) in checks.items()
               if not ok]
        if bad:
            raise ValueError(f"invalid training configuration: {'; '.join(bad)}")

    def epsilon_decay_steps(self, planned_steps: int, episode_steps: int = 1) -> int:
        """Steps over which epsilon falls in a run that plans ``planned_steps`` environment steps at its start
        (per episode: the planned episodes plus one, in steps, the authors' ``1 / (episodes + 1)``)."""
        if self.epsilon_schedule == "per_episode":
            return planned_steps + episode_steps
        return round(self.epsilon_decay_fraction * planned_steps)

    def epsilon(self, step: int, decay_steps: int, episode_steps: int = 1) -> float:
        """Exploration rate at environment step ``step`` (0-based): linear from start to end over ``decay_steps``,
        or (per episode) lowered at the start of each episode of ``episode_steps`` steps."""
        if decay_steps <= 0:
            return self.epsilon_end
        if self.epsilon_schedule == "per_episode":
            done = (step // episode_steps) * episode_steps  # steps of the episodes already finished
            return max(self.epsilon_end, self.epsilon_start * (1.0 - done / decay_steps))
        frac = min(1.0, step / decay_steps)
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden_sizes"] = list(self.hidden_sizes)
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown training configuration keys {sorted(unknown)}; known: {sorted(known)}")
        return cls(**dict(data))  # __post_init__ types and checks every value

    @classmethod
    def help_of(cls, name: str) -> str:
        return next(f.metadata["doc"] for f in dataclasses.fields(cls) if f.name == name)
