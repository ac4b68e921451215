"""policies: what an agent observes, does and is rewarded for, how it is trained and how it is judged.

At the top, what training, evaluation and the flying agent share: :mod:`~policies.mdp` (observation, actions,
reward: the one definition), :mod:`~policies.rewards` (the alternative fleet-EE reward), :mod:`~policies.protocol`
(what a fleet policy is), :mod:`~policies.env` (the batched environment and its PettingZoo twin),
:mod:`~policies.checkpoint`, :mod:`~policies.stacked` and :mod:`~policies.flight` (the policy file, its one
network kernel, the flight numbers it carries), :mod:`~policies.seeding` and :mod:`~policies.progress`.

- :mod:`policies.training`: the recipes, set-ups and hyperparameters, the fleet-batched DDQN learner, ``uav-train``.
- :mod:`policies.evaluation`: the one Monte-Carlo engine, the policy registry, ``uav-eval`` and its grid, figures.
- :mod:`policies.baselines` and :mod:`policies.maddpg`: the policies MAD-DDQN is compared with.
- :mod:`policies.fleet_queries`: what ``uav-fleet`` (which imports neither the world nor torch) asks as processes.

Importing this package loads nothing heavy: :mod:`policies.mdp` needs numpy only, so the flying agent can use it
without the simulator or torch.
"""

__version__ = "0.1.0"
