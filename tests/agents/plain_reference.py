"""Plain torch SAC and RTAC updates: one ``nn.Sequential`` per network, plain Adam.

The reference for the optimised agents (ensemble ``baddbmm`` twins, fused Adam, foreach
Polyak, noise drawn up front, bf16 off): written from docs/design.md with nothing shared but the
initial parameters, so equal results over many updates show that the optimisations left the
math alone. Noise comes from a generator in the agent's initial state, in the agent's order.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn
from torch.func import functional_call

from rtrl.agents import RTAC, SAC
from rtrl.buffers.batch import Batch

LOG2 = math.log(2.0)


def member(ensemble: nn.Module, index: int, activate_last: bool) -> nn.Sequential:
    """Member ``index`` of an ``EnsembleMLP``/``EnsembleLinear`` as a plain ``nn.Sequential``."""
    layers: list[nn.Module] = []
    ensemble_layers = list(getattr(ensemble, "layers", [ensemble]))
    for i, layer in enumerate(ensemble_layers):
        linear = nn.Linear(layer.weight.shape[1], layer.weight.shape[2], dtype=layer.weight.dtype)
        with torch.no_grad():
            linear.weight.copy_(layer.weight[index].T)
            linear.bias.copy_(layer.bias[index, 0])
        layers.append(linear)
        if i < len(ensemble_layers) - 1 or activate_last:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def squashed(out: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Tanh-Gaussian sample and log-prob from a head's output ``(B, 2A)`` and ``ε``."""
    mean, log_std = out.chunk(2, -1)
    log_std = log_std.clamp(-20.0, 2.0)
    u = mean + log_std.exp() * noise
    log_normal = (-0.5 * noise**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    log_det = (2.0 * (LOG2 - u - nn.functional.softplus(-2.0 * u))).sum(-1)
    return torch.tanh(u), log_normal - log_det


def frozen(net: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``net(x)`` with its parameters as constants (gradient to ``x`` only)."""
    return functional_call(net, {k: v.detach() for k, v in net.named_parameters()}, (x,))


class PopArtStats:
    """Scalar Pop-Art statistics as plain floats (docs/design.md, "Pop-Art")."""

    def __init__(self, beta: float) -> None:
        self.mu, self.nu, self.sigma, self.n, self.beta = 0.0, 1.0, 1.0, 0, beta

    def update(self, y: torch.Tensor, last_layers: list[nn.Linear]) -> None:
        step = max(1.0 / (self.n + 1), self.beta)
        mu = self.mu + step * (y.mean().item() - self.mu)
        nu = self.nu + step * ((y**2).mean().item() - self.nu)
        sigma = math.sqrt(min(max(nu - mu**2, 1e-8), 1e12))
        if self.n >= 8:
            with torch.no_grad():
                for layer in last_layers:
                    layer.weight.mul_(self.sigma / sigma)
                    layer.bias.copy_((self.sigma * layer.bias + self.mu - mu) / sigma)
        self.mu, self.nu, self.sigma, self.n = mu, nu, sigma, self.n + 1

    def follow(self, source: PopArtStats, tau: float) -> None:
        self.mu += tau * (source.mu - self.mu)
        self.nu += tau * (source.nu - self.nu)
        self.sigma += tau * (source.sigma - self.sigma)


class PlainSAC:
    """SAC with Pop-Art, from an agent's initial parameters."""

    def __init__(self, agent: SAC) -> None:
        self.cfg = agent.config
        self.actor = copy.deepcopy(agent.actor)
        self.q = [member(agent.critic, i, False) for i in range(2)]
        self.q_target = [member(agent.critic_target, i, False) for i in range(2)]
        self.stats = PopArtStats(self.cfg.pop_art_beta)
        self.stats_target = PopArtStats(self.cfg.pop_art_beta)
        params = [*self.actor.parameters(), *(p for q in self.q for p in q.parameters())]
        self.optimizer = torch.optim.Adam(params, lr=self.cfg.lr, foreach=False)
        self.generator = torch.Generator().manual_seed(0)
        self.generator.set_state(agent.generator.get_state())

    def update(self, b: Batch) -> None:
        cfg, alpha = self.cfg, self.cfg.entropy_scale
        s, s2 = b.obs, b.next_obs
        assert isinstance(s, torch.Tensor)
        assert isinstance(s2, torch.Tensor)
        eps2, eps = (torch.randn(b.action.shape, generator=self.generator) for _ in range(2))
        with torch.no_grad():
            a2, logp2 = squashed(self.actor.head.linear(self.actor.trunk(s2)), eps2)
            sa2 = torch.cat([s2, a2], -1)
            q_next = torch.min(self.q_target[0](sa2), self.q_target[1](sa2)).squeeze(-1)
            q_next = self.stats_target.sigma * q_next + self.stats_target.mu
            y = cfg.reward_scale * b.reward + cfg.gamma * (1 - b.terminated) * (
                q_next - alpha * logp2
            )
        self.stats.update(y, [q[-1] for q in self.q])
        mu, sigma = self.stats.mu, self.stats.sigma
        sa = torch.cat([s, b.action], -1)
        critic = sum(((q(sa).squeeze(-1) - (y - mu) / sigma) ** 2).mean() for q in self.q)
        a_new, logp = squashed(self.actor.head.linear(self.actor.trunk(s)), eps)
        sa_new = torch.cat([s, a_new], -1)
        q_pi = torch.min(frozen(self.q[0], sa_new), frozen(self.q[1], sa_new)).squeeze(-1)
        actor = ((alpha * logp - (sigma * q_pi + mu)).mean() - mu) / sigma
        self.optimizer.zero_grad()
        (critic + actor).backward()
        self.optimizer.step()
        with torch.no_grad():
            for target, online in zip(self.q_target, self.q, strict=True):
                for pt, p in zip(target.parameters(), online.parameters(), strict=True):
                    pt.add_(cfg.tau * (p - pt))
        self.stats_target.follow(self.stats, cfg.tau)


class PlainRTAC:
    """Merged-network RTAC with Pop-Art, from an agent's initial parameters."""

    def __init__(self, agent: RTAC) -> None:
        self.cfg, self.agent = agent.config, agent
        self.nets = [self._network(agent.model, i) for i in range(2)]
        self.targets = [self._network(agent.model_target, i) for i in range(2)]
        self.stats = PopArtStats(self.cfg.pop_art_beta)
        self.stats_target = PopArtStats(self.cfg.pop_art_beta)
        params = [p for net in self.nets for part in net.values() for p in part.parameters()]
        self.optimizer = torch.optim.Adam(params, lr=self.cfg.lr, foreach=False)
        self.generator = torch.Generator().manual_seed(0)
        self.generator.set_state(agent.generator.get_state())

    @staticmethod
    def _network(model: nn.Module, i: int) -> dict[str, nn.Module]:
        return {
            "trunk": member(model.trunk, i, True),
            "value": member(model.value_head, i, False),
            "policy": copy.deepcopy(model.policy_heads[i].linear),
        }

    def _value(self, net: dict[str, nn.Module], x: torch.Tensor, *, const: bool) -> torch.Tensor:
        run = frozen if const else (lambda m, v: m(v))
        return run(net["value"], run(net["trunk"], x)).squeeze(-1)

    def update(self, b: Batch) -> None:
        cfg = self.cfg
        x, x2 = b.obs, b.next_obs
        assert isinstance(x, torch.Tensor)
        assert isinstance(x2, torch.Tensor)
        eps = torch.randn(b.action.shape, generator=self.generator)
        features = [net["trunk"](x) for net in self.nets]
        action, logp = squashed(self.nets[0]["policy"](features[0]), eps)
        start, stop = self.agent._action_start, self.agent._action_stop
        next_x = torch.cat([x2[:, :start], action, x2[:, stop:]], -1)
        bootstrap = cfg.gamma * (1 - b.terminated)
        with torch.no_grad():
            v_bar = torch.min(*(self._value(t, next_x, const=True) for t in self.targets))
            v_bar = self.stats_target.sigma * v_bar + self.stats_target.mu
            y = cfg.reward_scale * b.reward + bootstrap * v_bar - cfg.entropy_scale * logp
        self.stats.update(y, [net["value"][-1] for net in self.nets])
        mu, sigma = self.stats.mu, self.stats.sigma
        value = sum(
            ((net["value"](f).squeeze(-1) - (y - mu) / sigma) ** 2).mean()
            for net, f in zip(self.nets, features, strict=True)
        )
        v_next = torch.min(*(self._value(net, next_x, const=True) for net in self.nets))
        policy = (cfg.entropy_scale * logp - bootstrap * (sigma * v_next + mu)).mean()
        policy = (policy - mu) / sigma
        self.optimizer.zero_grad()
        (cfg.beta * policy + (1 - cfg.beta) * value).backward()
        self.optimizer.step()
        with torch.no_grad():
            for target, net in zip(self.targets, self.nets, strict=True):
                for key in net:
                    for pt, p in zip(target[key].parameters(), net[key].parameters(), strict=True):
                        pt.add_(cfg.tau * (p - pt))
        self.stats_target.follow(self.stats, cfg.tau)
