"""RTAC on rows whose next action a staggered worker decided from an older observation
(docs/realtime.md, "Policies slower than a step"): the policy loss takes ``ã`` from the
decision's own observation, exactly as RTAC's on the batch whose ``obs`` it was."""

from __future__ import annotations

import torch

from rtrl.agents import RTAC
from rtrl.buffers.batch import Batch
from tests.agents.agent_testlib import (
    action_space,
    make_batch,
    obs_space,
    outside_noise,
    rtac_config,
    rtmdp_layout,
)

AGES = [1, 4, 0, 2, 4, 1, 3]  # make_batch's 7 rows; 0: a late rule chose the action


def staggered(batch: Batch, decision_obs: torch.Tensor, ages: list[int] = AGES) -> Batch:
    extras = {
        "age": torch.tensor(ages, dtype=torch.int16),
        "chosen": torch.tensor([float(a == 1) for a in ages]),
        "decision_obs": decision_obs,
    }
    return batch._replace(extras=extras)


def rows(batch: Batch, index: list[int]) -> Batch:
    return batch.map(lambda t: t[torch.tensor(index)])


def agent(separate: bool = False) -> RTAC:
    return RTAC(rtac_config(separate=separate), obs_space(), action_space(), rtmdp_layout(), seed=4)


def test_the_policy_learns_from_what_each_decision_saw():
    for separate in (False, True):
        rtac, batch = agent(separate), make_batch()
        older = batch.obs.flip(0) + 0.5  # the observations the decisions were computed from
        noise = outside_noise(torch.Size((7, 1)), 1)[0]
        y = torch.randn(7, generator=torch.Generator().manual_seed(3))
        loss = rtac.losses(staggered(batch, older), y, noise)
        decided = [i for i, a in enumerate(AGES) if a > 0]
        # RTAC's own policy loss on those rows, had their obs been the decisions' ones
        seen = rows(batch._replace(obs=older), decided)
        alone = rtac.losses(seen, y[decided], noise[decided])
        torch.testing.assert_close(loss.policy, alone.policy, rtol=1e-6, atol=1e-6)
        # the value loss still reads each row's own x_t
        plain = rtac.losses(
            batch._replace(extras={"chosen": staggered(batch, older).extras["chosen"]}), y, noise
        )
        torch.testing.assert_close(loss.value, plain.value, rtol=1e-6, atol=1e-6)
        assert not torch.allclose(loss.policy, plain.policy)  # plain RTAC drops aged rows


def test_with_every_decision_from_its_own_observation_it_is_rtac():
    rtac, batch = agent(), make_batch()
    with_columns = staggered(batch, batch.obs.clone(), [1] * 7)
    noise = outside_noise(torch.Size((7, 1)), 1)[0]
    y = torch.randn(7, generator=torch.Generator().manual_seed(5))
    a, b = rtac.losses(with_columns, y, noise), rtac.losses(batch, y, noise)
    for name in ("value", "policy", "total"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name), rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(
        rtac.value_target(with_columns, noise), rtac.value_target(batch, noise)
    )
