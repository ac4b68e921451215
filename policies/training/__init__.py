"""Training MAD-DDQN: :mod:`.config` (every hyperparameter with its source), :mod:`.recipes` (the named recipes),
:mod:`.setups` (the letter's and the authors' set-ups), :mod:`.replay` and :mod:`.learner` (the fleet-batched
Double DQN, torch), :mod:`.train` (``uav-train``: the loop, validation, resumable state) and :mod:`.curves`
(learning curves). Only this package and :mod:`policies.maddpg.train` import torch.
"""
