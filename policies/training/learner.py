"""Double DQN for a fleet of independent agents, with the agents' networks stacked into one batched model.

Each agent j has its own online and target network 5-128-64-7 and its own RMSprop state, exactly as N separate
learners would. The weights are stored stacked, ``W[l]`` of shape ``[N, in, out]``, so one batched product
(``bmm``) per layer runs the whole fleet's forward and backward pass. The loss is the sum over agents of each
agent's mean squared TD error, so agent j's gradient is the gradient of its own loss alone; RMSprop works element
by element, and nothing couples the agents (no global gradient-norm clipping, no shared statistics).
:class:`PerAgentDDQN` is the plain one-network-per-agent version that most DQN code is; it serves as the
reference in the tests and the benchmarks.

Double DQN (van Hasselt et al. 2016): the online network picks ``argmax_a' Q(s', a')``, the target network values
it. Actions are taken from the online network (the authors' code acts on the target network, a bug not copied).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import nn

from ..stacked import stacked_forward
from .config import TrainConfig
from .replay import ReplayBatch

__all__ = ["StackedQNetwork", "StackedDDQN", "PerAgentDDQN", "layer_sizes", "greedy_epsilon_actions"]


def layer_sizes(obs_dim: int, n_actions: int, config: TrainConfig) -> list[int]:
    return [obs_dim, *config.hidden_sizes, n_actions]


class StackedQNetwork:
    """``N`` ReLU MLPs as plain tensors: weights ``[N, in, out]``, biases ``[N, 1, out]``; input ``[N, B, in]``.

    No autograd: :class:`StackedDDQN` computes its own gradients. :meth:`rows` gives a view of some of the
    networks that shares their storage.
    """

    def __init__(self, weights: list[torch.Tensor], biases: list[torch.Tensor]):
        self.weights, self.biases = weights, biases
        self.n_agents = weights[0].shape[0]
        self.sizes = [weights[0].shape[1]] + [w.shape[2] for w in weights]

    @classmethod
    def initialised(cls, n_agents: int, sizes: list[int], generator: torch.Generator | None = None):
        weights, biases = [], []
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / math.sqrt(fan_in)  # torch.nn.Linear's default initialisation, per agent
            weights.append(torch.empty(n_agents, fan_in, fan_out).uniform_(-bound, bound, generator=generator))
            biases.append(torch.empty(n_agents, 1, fan_out).uniform_(-bound, bound, generator=generator))
        return cls(weights, biases)

    def rows(self, lo: int, hi: int) -> StackedQNetwork:
        return StackedQNetwork([w[lo:hi] for w in self.weights], [b[lo:hi] for b in self.biases])

    def __call__(self, x: torch.Tensor, keep: list[torch.Tensor] | None = None) -> torch.Tensor:
        """Forward pass; ``keep``, if given, collects each hidden layer's (post-ReLU) activation."""
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            # bmm then add: baddbmm(b, ...) with a broadcast bias leaves its output in a layout that the next
            # product first copies.
            x = torch.bmm(x, w).add_(b)
            if i < last:
                x.relu_()
                if keep is not None:
                    keep.append(x)
        return x

    def q_by_action(self, x: torch.Tensor, keep: list[torch.Tensor] | None = None) -> torch.Tensor:
        """The forward pass with its output transposed: ``Q [N, A, B]`` for ``x [N, B, in]`` (the learner's form).

        The output layer is computed as ``W^T @ h^T``: with only A outputs, MKL's batched product is faster with the
        long batch dimension as its columns (``benchmarks/bench_learner.py`` times both forms).
        """
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            x = torch.bmm(x, w).add_(b).relu_()
            if keep is not None:
                keep.append(x)
        return torch.bmm(self.weights[-1].transpose(1, 2), x.transpose(1, 2)).add_(self.biases[-1].transpose(1, 2))

    def copy_(self, other: StackedQNetwork) -> None:
        for mine, theirs in zip(self.weights + self.biases, other.weights + other.biases, strict=True):
            mine.copy_(theirs)

    def numpy_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """``[(W [N, in, out], b [N, out]), ...]`` as float32 numpy copies (what a checkpoint stores)."""
        return [(w.numpy().copy(), b.numpy()[:, 0, :].copy()) for w, b in zip(self.weights, self.biases, strict=True)]


def greedy_epsilon_actions(q: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
    """Per agent: a uniform random action with probability ``epsilon``, else the argmax of ``q [N, A]``."""
    greedy = q.argmax(axis=-1)
    explore = rng.random(greedy.shape) < epsilon
    return np.where(explore, rng.integers(0, q.shape[-1], size=greedy.shape), greedy)


class StackedDDQN:
    """The fleet's N Double DQN learners in one stacked model (see the module docstring).

    Online and target networks live in one stack of ``2N`` networks (online ``0..N-1``, target ``N..2N-1``), so the
    next-state pass of both is one batched product per layer. The update writes its backward pass and RMSprop out
    by hand, on the stacked tensors: with one taken action per sample the gradient is simple (the output layer's
    input gradient is the taken action's weight column times the TD error, a gather). The output layer's weight
    is stored output-major (``[2N, in, out]`` as a transposed view of ``[2N, out, in]`` memory), so that its
    products and its gradient run in the layout MKL is fast at; they sum in another order than autograd's, so the
    weights agree with it to float32 rounding, not bit for bit. ``tests/unit/test_learner.py`` checks the update against
    :class:`PerAgentDDQN` (autograd and ``torch.optim.RMSprop``): 1e-5 after 50 updates, 1e-6 after 20 at the
    paper's batch; ``benchmarks/bench_learner_ab.py`` against autograd over the same stacked tensors.
    """

    def __init__(self, n_agents: int, obs_dim: int, n_actions: int, config: TrainConfig):
        self.config, self.n_agents = config, n_agents
        self.sizes = layer_sizes(obs_dim, n_actions, config)
        gen = torch.Generator().manual_seed(config.seed)
        online = StackedQNetwork.initialised(n_agents, self.sizes, gen)
        weights = [torch.cat([w, w]) for w in online.weights]
        weights[-1] = weights[-1].transpose(1, 2).contiguous().transpose(1, 2)  # output-major memory
        both = StackedQNetwork(weights, [torch.cat([b, b]) for b in online.biases])
        self.both = both
        self.online = both.rows(0, n_agents)
        self.target = both.rows(n_agents, 2 * n_agents)
        self.square_avg = [torch.zeros_like(p) for p in self.online.weights + self.online.biases]  # (same layout)
        # numpy views of the online weights (every update writes them in place): what acting runs on
        self._online_numpy = [(w.numpy(), b.numpy()[:, 0, :]) for w, b in zip(self.online.weights,
                                                                              self.online.biases, strict=True)]
        self.learning_steps = 0

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """``Q [N, A]`` of the online network for one observation per agent ``[N, obs_dim]``."""
        return stacked_forward(self._online_numpy, np.asarray(obs, dtype=np.float32)[:, None, :])[:, 0]

    def act(self, obs: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
        return greedy_epsilon_actions(self.q_values(obs), epsilon, rng)

    def act_batch(self, obs: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
        """Epsilon-greedy actions ``[B, N]`` for ``obs [B, N, obs_dim]`` (B worlds); with B = 1 it draws exactly
        what :meth:`act` draws.

        Acting runs the online network through numpy (:func:`policies.stacked.stacked_forward`, what a deployed
        policy runs): for a few observations torch's per-call overhead, and its thread pool on a busy machine,
        cost many times the arithmetic.
        """
        x = np.ascontiguousarray(np.swapaxes(obs, 0, 1), dtype=np.float32)  # [N, B, in]
        q = stacked_forward(self._online_numpy, x).swapaxes(0, 1)  # [B, N, A]
        return greedy_epsilon_actions(q, epsilon, rng)

    @torch.no_grad()
    def update(self, batch: ReplayBatch) -> float:
        """One learning step on ``batch`` (``[N, B, ...]``); returns the summed per-agent mean loss."""
        c, n = self.config, self.n_agents
        obs, actions, rewards, next_obs, dones = (torch.from_numpy(np.ascontiguousarray(x)) for x in batch)
        # Targets: the online half picks a' = argmax Q(s', .), the target half values it (Q as [2N, A, B]).
        q_next = self.both.q_by_action(next_obs.repeat(2, 1, 1))
        best = q_next[:n].max(dim=1, keepdim=True).indices  # (argmax's first maximum; argmax over dim 1 is slower)
        y = rewards + c.gamma * (1.0 - dones) * q_next[n:].gather(1, best).squeeze(1)
        # Online pass on s, keeping the hidden activations for the backward pass.
        hidden: list[torch.Tensor] = []
        q = self.online.q_by_action(obs, keep=hidden)
        act = actions.unsqueeze(1)  # [N, 1, B]
        err = q.gather(1, act).squeeze(1) - y
        loss = float(torch.square(err).mean(dim=1).sum())
        self._rmsprop(self._gradients(obs, hidden, actions, (2.0 / obs.shape[1]) * err))
        self.learning_steps += 1
        if self.learning_steps % c.target_update_every == 0:
            self.sync_target()
        return loss

    def _gradients(self, obs: torch.Tensor, hidden: list[torch.Tensor], actions: torch.Tensor,
                   d_q: torch.Tensor) -> list[torch.Tensor]:
        """Gradients (weights, then biases) of sum_j mean_b (q_j(s_b, a_b) - y_b)^2, whose derivative with respect
        to the taken action's output is ``d_q [N, B]``; the other outputs get none."""
        weights = self.online.weights
        d_out = torch.zeros(self.n_agents, weights[-1].shape[2], obs.shape[1])  # [N, A, B]
        d_out.scatter_(1, actions.unsqueeze(1), d_q.unsqueeze(1))
        grads_w = [torch.bmm(d_out, hidden[-1]).transpose(1, 2)]  # in the output layer's output-major layout
        grads_b = [d_out.sum(dim=2).unsqueeze(1)]
        # The last hidden layer's gradient: each sample's taken-action weight column times its d_q (a gather, the
        # same numbers as the product with the one-hot d_out).
        n, n_out, n_in = weights[-1].shape[0], weights[-1].shape[2], weights[-1].shape[1]
        rows = (actions + n_out * torch.arange(n).unsqueeze(1)).view(-1)  # agent j's action a: row j * A + a
        grad = weights[-1].transpose(1, 2).reshape(n * n_out, n_in).index_select(0, rows).view(n, -1, n_in)
        grad.mul_(d_q.unsqueeze(-1))
        inputs = [obs, *hidden]
        for layer in range(len(weights) - 2, -1, -1):
            # ReLU: pass the gradient where the activation is positive (one fused op; a float-by-bool multiply
            # would first convert the mask)
            grad = torch.ops.aten.threshold_backward(grad, inputs[layer + 1], 0.0)
            grads_w.append(torch.bmm(inputs[layer].transpose(1, 2), grad))
            grads_b.append(grad.sum(dim=1, keepdim=True))
            if layer:
                grad = torch.bmm(grad, weights[layer].transpose(1, 2))
        return grads_w[::-1] + grads_b[::-1]

    def _rmsprop(self, grads: list[torch.Tensor]) -> None:
        """``torch.optim.RMSprop`` (not centred, no momentum), element by element on each stacked tensor (the
        ``_foreach`` ops run the same per-tensor kernels, with fewer Python calls)."""
        c = self.config
        params, avgs = self.online.weights + self.online.biases, self.square_avg
        torch._foreach_mul_(avgs, c.rmsprop_alpha)
        torch._foreach_addcmul_(avgs, grads, grads, value=1.0 - c.rmsprop_alpha)
        denom = torch._foreach_sqrt(avgs)
        torch._foreach_add_(denom, c.rmsprop_eps)
        torch._foreach_addcdiv_(params, grads, denom, value=-c.learning_rate)

    def sync_target(self) -> None:
        self.target.copy_(self.online)

    def state_dict(self) -> dict[str, Any]:
        # contiguous: the saved state does not depend on the layout the products run in
        return {"weights": [w.contiguous() for w in self.both.weights], "biases": list(self.both.biases),
                "square_avg": [a.contiguous() for a in self.square_avg], "learning_steps": self.learning_steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for mine, theirs in zip(self.both.weights + self.both.biases + self.square_avg,
                                list(state["weights"]) + list(state["biases"]) + list(state["square_avg"]),
                                strict=True):
            if mine.shape != theirs.shape:
                raise ValueError(f"learner state of shape {tuple(theirs.shape)} does not fit {tuple(mine.shape)}")
            mine.copy_(theirs)
        self.learning_steps = int(state["learning_steps"])


class PerAgentDDQN:
    """The same learners written the usual way: one ``nn.Sequential`` and one optimiser per agent, in a loop."""

    def __init__(self, n_agents: int, obs_dim: int, n_actions: int, config: TrainConfig,
                 init_from: StackedQNetwork | None = None):
        """``init_from``: copy agent j's initial weights from network j of a stack (for like-for-like tests)."""
        self.config = config
        sizes = layer_sizes(obs_dim, n_actions, config)

        def mlp() -> nn.Sequential:
            layers: list[nn.Module] = []
            for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
                layers.append(nn.Linear(a, b))
                if i < len(sizes) - 2:
                    layers.append(nn.ReLU())
            return nn.Sequential(*layers)

        self.online = [mlp() for _ in range(n_agents)]
        if init_from is not None:  # copy agent j's slice of the stacked weights (nn.Linear stores [out, in])
            with torch.no_grad():
                for j, net in enumerate(self.online):
                    linears = [m for m in net if isinstance(m, nn.Linear)]
                    for lin, w, b in zip(linears, init_from.weights, init_from.biases, strict=True):
                        lin.weight.copy_(w[j].T)
                        lin.bias.copy_(b[j, 0])
        self.target = [mlp() for _ in range(n_agents)]
        for t, o in zip(self.target, self.online, strict=True):
            t.load_state_dict(o.state_dict())
            t.requires_grad_(False)
        self.optimizers = [torch.optim.RMSprop(n.parameters(), lr=config.learning_rate, alpha=config.rmsprop_alpha,
                                               eps=config.rmsprop_eps) for n in self.online]
        self.learning_steps = 0

    def update(self, batch: ReplayBatch) -> float:
        total = 0.0
        for j, (online, target, opt) in enumerate(zip(self.online, self.target, self.optimizers, strict=True)):
            obs, actions, rewards, next_obs, dones = (torch.from_numpy(np.ascontiguousarray(x[j])) for x in batch)
            with torch.no_grad():
                best_next = online(next_obs).argmax(dim=-1, keepdim=True)
                y = rewards + self.config.gamma * (1.0 - dones) * target(next_obs).gather(-1, best_next).squeeze(-1)
            q = online(obs).gather(-1, actions.unsqueeze(-1)).squeeze(-1)
            loss = torch.square(q - y).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach())
        self.learning_steps += 1
        if self.learning_steps % self.config.target_update_every == 0:
            for t, o in zip(self.target, self.online, strict=True):
                t.load_state_dict(o.state_dict())
        return total
