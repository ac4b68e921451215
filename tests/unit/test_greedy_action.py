"""The agent's greedy action: numpy's argmax of the Q-values (the first of equal maxima), and none (so the agent
hovers) where an observation or a Q-value is not finite, -inf included."""

import numpy as np
import pytest

from uav_ctrl.steps import _greedy

OBS = np.array([0.2, 0.4, 0.5, 0.1, 0.3], dtype=np.float32)


def test_the_greedy_action_is_numpys_argmax_ties_to_the_first():
    rng = np.random.default_rng(4)
    for _ in range(200):
        q = rng.integers(-3, 3, size=7).astype(np.float32)  # small integers: many ties
        assert _greedy(OBS, q) == int(q.argmax())
    assert _greedy(OBS, np.array([1.0, 5.0, 5.0, -2.0, 5.0, 0.0, 0.0], dtype=np.float32)) == 1


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_no_action_from_a_non_finite_q_value_or_observation(bad):
    q = np.arange(7, dtype=np.float32)
    q_bad = q.copy()
    q_bad[2] = bad  # -inf would not be the argmax: the check is not argmax's
    assert _greedy(OBS, q_bad) is None
    obs_bad = OBS.copy()
    obs_bad[4] = bad
    assert _greedy(obs_bad, q) is None
    assert _greedy(OBS, q) == 6
