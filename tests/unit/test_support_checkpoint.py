"""The tests' torch-free checkpoint writer (``tests.support.agentfleet``) against the trainer it stands in for."""

import numpy as np
import pytest

from tests.support.agentfleet import untrained_layers


@pytest.mark.parametrize(("n_agents", "obs_dim", "seed"), [(1, 5, 0), (3, 5, 0), (3, 9, 5), (4, 5, 7), (12, 5, 9)])
def test_the_numpy_writer_gives_the_untrained_learners_weights_bit_for_bit(n_agents, obs_dim, seed):
    from policies.training.config import TrainConfig
    from policies.training.learner import StackedDDQN  # torch is the subject here: the reference

    learner = StackedDDQN(n_agents, obs_dim, 7, TrainConfig(seed=seed))
    ours = untrained_layers(n_agents, learner.sizes, seed)
    for (w, b), (w_ref, b_ref) in zip(ours, learner.online.numpy_layers(), strict=True):
        assert w.dtype == b.dtype == np.float32
        assert np.array_equal(w, w_ref) and np.array_equal(b, b_ref)
