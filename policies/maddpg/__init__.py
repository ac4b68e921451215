"""MADDPG in the style of Liu et al. (IEEE TMC 2020), the letter's baseline.

Decentralised actors map an agent's own observation (the MAD-DDQN observation of :mod:`policies.mdp`) to a
continuous 2-D move of up to ``max_move_m`` at one fixed, stated altitude; during training each agent's critic sees
every agent's observation and move (centralised training, decentralised execution). The training reward ignores
interference (:mod:`policies.maddpg.coverage`); the evaluation flies the actors in the real, interfering world.

- :mod:`.policy`: the numpy actor, its policy file (safetensors, kind ``maddpg-actor``) and continuous stepping.
- :mod:`.coverage`: Liu-style coverage, fairness and energy reward.
- :mod:`.train`: ``python -m policies.maddpg.train --uavs N --out DIR`` (torch).
"""

from .policy import KIND, MaddpgPolicy, load_maddpg, policy_kind, save_maddpg, step_moves

__all__ = ["KIND", "MaddpgPolicy", "load_maddpg", "policy_kind", "save_maddpg", "step_moves"]
