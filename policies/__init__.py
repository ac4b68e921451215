"""policies: what an agent observes, does and is rewarded for (:mod:`policies.mdp`), the training environment
(:mod:`policies.env`), learners, baselines, evaluation and checkpoints.

Importing this package loads nothing heavy: :mod:`policies.mdp` needs numpy only, so the flying agent can use it
without the simulator or torch.
"""

__version__ = "0.1.0"
