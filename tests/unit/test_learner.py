"""The stacked fleet learner against N plain per-agent learners, and Double DQN's target."""

import numpy as np
import pytest
import torch

from policies.training.config import TrainConfig
from policies.training.learner import PerAgentDDQN, StackedDDQN, greedy_epsilon_actions
from policies.training.replay import ReplayMemory


def filled_memory(n_agents, size, seed=0):
    rng = np.random.default_rng(seed)
    mem = ReplayMemory(2000, n_agents, 5, rng)
    for _ in range(size):
        mem.add(rng.random((n_agents, 5)), rng.integers(0, 7, n_agents), rng.normal(0, 1, n_agents),
                rng.random((n_agents, 5)), rng.random(n_agents) < 0.05)
    return mem


@pytest.mark.parametrize("n_agents", [1, 3, 6])
def test_stacked_learner_equals_separate_per_agent_learners_after_50_updates(n_agents):
    torch.manual_seed(0)
    config = TrainConfig(batch_size=128, target_update_every=20, learning_rate=1e-3, seed=3)
    stacked = StackedDDQN(n_agents, 5, 7, config)
    separate = PerAgentDDQN(n_agents, 5, 7, config, init_from=stacked.online)
    mem = filled_memory(n_agents, 1000)
    for _ in range(50):
        batch = mem.sample(128)
        loss_stacked = stacked.update(batch)
        loss_separate = separate.update(batch)
        assert loss_stacked == pytest.approx(loss_separate, rel=1e-4)
    for j in range(n_agents):
        for net, stacked_net in ((separate.online[j], stacked.online), (separate.target[j], stacked.target)):
            linears = [m for m in net if isinstance(m, torch.nn.Linear)]
            for lin, w, b in zip(linears, stacked_net.weights, stacked_net.biases, strict=True):
                assert torch.allclose(lin.weight.T, w[j], atol=1e-5)
                assert torch.allclose(lin.bias, b[j, 0], atol=1e-5)
    # and training moved the weights (the comparison is not between two untouched copies)
    fresh = StackedDDQN(n_agents, 5, 7, config)
    assert not torch.allclose(fresh.online.weights[1], stacked.online.weights[1], atol=1e-4)


def test_one_agents_batch_does_not_change_another_agents_weights():
    config = TrainConfig(batch_size=64, seed=1)
    a = StackedDDQN(3, 5, 7, config)
    b = StackedDDQN(3, 5, 7, config)
    mem = filled_memory(3, 500)
    batch = mem.sample(64)
    other = batch._replace(rewards=batch.rewards.copy())
    other.rewards[2] += 10.0  # only agent 2's data differ
    a.update(batch)
    b.update(other)
    for wa, wb in zip(a.online.weights, b.online.weights, strict=True):
        assert torch.equal(wa[:2], wb[:2]) and not torch.equal(wa[2], wb[2])


def test_double_dqn_target_uses_online_argmax_and_target_value():
    config = TrainConfig(batch_size=1, gamma=0.5, learning_rate=0.0, seed=0)
    learner = StackedDDQN(1, 5, 7, config)
    with torch.no_grad():  # make the target network differ from the online one
        for w in learner.target.weights:
            w.mul_(-1.0)
    rng = np.random.default_rng(0)
    s, s2 = rng.random((1, 1, 5), dtype=np.float32), rng.random((1, 1, 5), dtype=np.float32)
    q_online_next = learner.online(torch.from_numpy(s2))[0, 0]
    q_target_next = learner.target(torch.from_numpy(s2))[0, 0]
    q_now = learner.online(torch.from_numpy(s))[0, 0, 3]
    y = 1.0 + 0.5 * q_target_next[q_online_next.argmax()]
    from policies.training.replay import ReplayBatch
    batch = ReplayBatch(s, np.array([[3]]), np.array([[1.0]], np.float32), s2, np.array([[0.0]], np.float32))
    loss = learner.update(batch)
    assert loss == pytest.approx(float((q_now - y) ** 2), rel=1e-5)
    done = batch._replace(dones=np.array([[1.0]], np.float32))
    assert learner.update(done) == pytest.approx(float((q_now - 1.0) ** 2), rel=1e-5)  # no bootstrap at the end


def test_target_network_is_copied_every_n_learning_steps():
    config = TrainConfig(batch_size=32, target_update_every=5, learning_rate=1e-2, seed=0)
    learner = StackedDDQN(2, 5, 7, config)
    mem = filled_memory(2, 200)
    for step in range(1, 11):
        learner.update(mem.sample(32))
        same = torch.equal(learner.online.weights[0], learner.target.weights[0])
        assert same == (step % 5 == 0)


def test_epsilon_schedule_is_linear_then_flat():
    c = TrainConfig(episodes=10, epsilon_decay_fraction=0.5)
    decay = c.epsilon_decay_steps(10 * 100)
    assert decay == 500
    assert c.epsilon(0, decay) == 1.0
    assert c.epsilon(250, decay) == pytest.approx(1.0 - 0.5 * 0.99)
    assert c.epsilon(500, decay) == pytest.approx(0.01) and c.epsilon(999, decay) == pytest.approx(0.01)


def test_epsilon_greedy_explores_at_the_given_rate_and_is_greedy_otherwise():
    rng = np.random.default_rng(0)
    q = np.zeros((4, 7))
    q[:, 5] = 1.0
    assert (greedy_epsilon_actions(q, 0.0, rng) == 5).all()
    draws = np.stack([greedy_epsilon_actions(q, 0.3, rng) for _ in range(5000)])
    assert np.mean(draws != 5) == pytest.approx(0.3 * 6 / 7, abs=0.02)


def test_replay_memory_is_a_ring_and_samples_each_agent_independently():
    rng = np.random.default_rng(0)
    mem = ReplayMemory(10, 2, 5, rng)
    for i in range(15):
        mem.add(np.full((2, 5), i), [i % 7, i % 7], [i, i], np.full((2, 5), i + 1), [False, False])
    assert len(mem) == 10 and set(mem.rewards[:, 0]) == set(range(5, 15))
    batch = mem.sample(8)
    assert batch.obs.shape == (2, 8, 5) and batch.actions.shape == (2, 8)
    assert not np.array_equal(batch.rewards[0], batch.rewards[1])  # own indices per agent
    assert np.array_equal(batch.obs[0, :, 0], batch.rewards[0])  # rows stay whole transitions
    with pytest.raises(ValueError, match="fewer than a batch"):
        ReplayMemory(10, 2, 5, rng).sample(4)


def test_replay_memory_keeps_a_ring_per_agent_and_stores_only_the_agents_asked_for():
    mem = ReplayMemory(4, 2, 5, np.random.default_rng(0))
    for i in range(6):  # agent 1 stops storing after its third transition (its episode ended)
        mem.add(np.full((2, 5), i), [1, 2], [i, i], np.full((2, 5), i + 1), [i == 5, i == 2], store=[True, i < 3])
    assert mem.sizes.tolist() == [4, 3] and len(mem) == 3
    assert sorted(mem.rewards[:, 0]) == [2, 3, 4, 5] and sorted(mem.rewards[:3, 1]) == [0, 1, 2]
    batches = [mem.sample(3) for _ in range(50)]
    rewards_1 = np.concatenate([b.rewards[1] for b in batches])
    assert set(rewards_1) == {0, 1, 2}  # agent 1 draws from its own three transitions only
    assert np.array_equal(np.concatenate([b.dones[1] for b in batches]), rewards_1 == 2)  # rows stay whole
    # a saved memory loads back into the same per-agent rings
    copy = ReplayMemory(4, 2, 5, np.random.default_rng(0))
    copy.load_state_dict(mem.state_dict())
    assert copy.sizes.tolist() == [4, 3] and copy.cursors.tolist() == mem.cursors.tolist()
    assert np.array_equal(copy.rewards, mem.rewards)
    with pytest.raises(ValueError, match="does not fit a memory"):
        ReplayMemory(2, 2, 5, np.random.default_rng(0)).load_state_dict(mem.state_dict())


def test_invalid_configuration_is_refused_naming_the_field():
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(batch_size=20_000)
    with pytest.raises(ValueError, match="unknown training configuration keys"):
        TrainConfig.from_dict({"batchsize": 3})


def test_a_briefly_trained_policy_beats_random_on_held_out_seeds(tmp_path):
    """Real training on a small fixed scenario, then paired Monte-Carlo evaluation on seeds never trained on."""
    from policies.baselines import RandomPolicy
    from policies.checkpoint import load_policy
    from policies.evaluation.evaluate import evaluate
    from policies.seeding import derive_seed
    from policies.training.train import Trainer, episode_seed
    from sim_bridge.world import load_scenario

    scenario = load_scenario(overrides={"uav.count": 2, "users.static_count": 150, "users.mobile_count": 50,
                                        "episode.max_steps": 200})
    config = TrainConfig(episodes=12, batch_size=128, seed=5)
    trainer = Trainer(scenario, config, tmp_path)
    policy = load_policy(trainer.run(progress=False))
    trained_seeds = {episode_seed(5, e) for e in range(12)}
    held_out = 987_654
    assert derive_seed(held_out, "world") not in trained_seeds
    ours = evaluate(policy, scenario, episodes=48, steps=200, seed=held_out)
    rnd = evaluate(RandomPolicy(seed=1), scenario, episodes=48, steps=200, seed=held_out)
    diff = np.array(ours["per_episode_ee_bpj"]) - np.array(rnd["per_episode_ee_bpj"])  # same worlds, paired
    sem = diff.std(ddof=1) / np.sqrt(len(diff))
    assert diff.mean() > 3 * sem, f"trained {ours['ee_bpj']:.0f} vs random {rnd['ee_bpj']:.0f} bit/J"
    assert ours["energy_j"] < rnd["energy_j"]


def test_replay_draws_the_same_indices_with_equal_counts_as_with_per_agent_counts():
    # sample() bounds its draw by a scalar when every agent holds as many transitions: numpy must give the numbers
    # the per-agent bounds give, or batches would depend on which path ran.
    for capacity, n_agents in ((10, 1), (2000, 4), (10_000, 6)):
        a, b = np.random.default_rng(3), np.random.default_rng(3)
        sizes = np.full(n_agents, capacity, dtype=np.int64)
        assert np.array_equal(a.integers(0, sizes[:, None], size=(n_agents, 256)),
                              b.integers(0, capacity, size=(n_agents, 256)))
        assert a.random() == b.random()  # and the stream goes on in step


def test_replay_batch_is_each_agents_own_rows():
    mem = filled_memory(3, 300, seed=4)
    state = np.random.default_rng(9).bit_generator.state
    mem.rng.bit_generator.state = state
    batch = mem.sample(64)
    idx = np.random.default_rng(9).integers(0, mem.sizes[:, None], size=(3, 64))
    agents = np.arange(3)[:, None]
    for got, stored in zip(batch, (mem.obs, mem.actions, mem.rewards, mem.next_obs, mem.dones), strict=True):
        assert np.array_equal(got, stored[idx, agents])


def test_acting_follows_the_online_network_as_it_learns_and_after_a_reload():
    config = TrainConfig(batch_size=64, learning_rate=1e-2, seed=2)
    learner = StackedDDQN(3, 5, 7, config)
    mem = filled_memory(3, 300)
    obs = np.random.default_rng(5).random((50, 3, 5), dtype=np.float32)

    def torch_q():
        with torch.no_grad():
            return learner.online(torch.from_numpy(obs.transpose(1, 0, 2).copy())).numpy().transpose(1, 0, 2)

    for _ in range(3):
        assert learner.act_batch(obs, 0.0, np.random.default_rng(0)).tolist() == torch_q().argmax(-1).tolist()
        assert learner.q_values(obs[0]) == pytest.approx(torch_q()[0], abs=1e-5)
        for _ in range(5):
            learner.update(mem.sample(64))  # acting sees the weights each update wrote
    other = StackedDDQN(3, 5, 7, TrainConfig(batch_size=64, seed=9))
    other.load_state_dict(learner.state_dict())
    assert np.array_equal(other.act_batch(obs, 0.0, np.random.default_rng(0)),
                          learner.act_batch(obs, 0.0, np.random.default_rng(0)))


def test_stacked_learner_stays_within_float32_rounding_of_per_agent_learners_at_the_papers_batch():
    # The stacked update sums in another order than autograd (its output layer runs transposed). With the
    # authors' RMSprop eps (0.01) nothing amplifies the rounding, so the weights stay within 1e-6 over 20 updates.
    config = TrainConfig(batch_size=1024, learning_rate=1e-3, target_update_every=5, rmsprop_eps=0.01, seed=4)
    stacked = StackedDDQN(2, 5, 7, config)
    separate = PerAgentDDQN(2, 5, 7, config, init_from=stacked.online)
    mem = filled_memory(2, 2000, seed=2)
    for _ in range(20):
        batch = mem.sample(1024)
        assert stacked.update(batch) == pytest.approx(separate.update(batch), rel=1e-6)
    for j in range(2):
        linears = [m for m in separate.online[j] if isinstance(m, torch.nn.Linear)]
        for lin, w, b in zip(linears, stacked.online.weights, stacked.online.biases, strict=True):
            assert torch.allclose(lin.weight.T, w[j], atol=1e-6) and torch.allclose(lin.bias, b[j, 0], atol=1e-6)
