"""RTAC on late rows of the real-time runtime (``extras["chosen"] == 0``): the value target
keeps the stored (applied) next action and drops the entropy term; the policy loss leaves
late rows out. Without the column, or with every row on time, nothing changes."""

from __future__ import annotations

import torch

from rtrl.agents.rtac import RTAC
from rtrl.buffers.batch import Batch
from tests.agents.agent_testlib import make_batch, outside_noise, set_popart
from tests.agents.test_rtac import make_rtac

LATE = torch.tensor([1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 0.0])


def with_chosen(batch: Batch, chosen: torch.Tensor) -> Batch:
    return batch._replace(extras={"chosen": chosen})


def agent() -> RTAC:
    rtac = make_rtac(gamma=0.9, entropy_scale=0.7, reward_scale=2.0)
    set_popart(rtac.popart, 1.5, 2.5, 40)
    set_popart(rtac.popart_target, 1.0, 2.0, 40)
    return rtac


def test_every_row_on_time_changes_nothing():
    rtac, batch = agent(), make_batch()
    (noise,) = outside_noise(batch.action.shape, 1)
    timed = with_chosen(batch, torch.ones(7))
    y, y_timed = rtac.value_target(batch, noise), rtac.value_target(timed, noise)
    assert torch.equal(y, y_timed)
    plain, late = rtac.losses(batch, y, noise), rtac.losses(timed, y, noise)
    torch.testing.assert_close(plain.policy, late.policy, rtol=1e-6, atol=0)
    assert torch.equal(plain.value, late.value)


def test_late_rows_bootstrap_on_the_stored_next_action_without_entropy():
    rtac, batch = agent(), make_batch()
    (noise,) = outside_noise(batch.action.shape, 1)
    y_plain = rtac.value_target(batch, noise)
    y = rtac.value_target(with_chosen(batch, LATE), noise)
    on = LATE > 0
    assert torch.equal(y[on], y_plain[on])
    cfg = rtac.config
    with torch.no_grad():
        v_stored = rtac.popart_target.unnormalize(
            rtac.model_target.value_at(batch.next_obs).amin(0)
        )
    want = cfg.reward_scale * batch.reward + cfg.gamma * (1 - batch.terminated) * v_stored
    torch.testing.assert_close(y[~on], want[~on], rtol=1e-6, atol=1e-6)
    assert not torch.allclose(y[~on], y_plain[~on])  # the substitution mattered here


def test_the_policy_loss_is_the_mean_over_on_time_rows():
    rtac, batch = agent(), make_batch()
    (noise,) = outside_noise(batch.action.shape, 1)
    timed = with_chosen(batch, LATE)
    y = rtac.value_target(timed, noise)
    got = rtac.losses(timed, y, noise).policy
    on = LATE > 0
    sub = Batch(*(t[on] for t in batch[:6]))
    want = rtac.losses(sub, y[on], noise[on]).policy
    torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-6)
    # and late rows' next observations reach the policy loss no more
    moved = timed._replace(next_obs=timed.next_obs + 5.0 * (~on).unsqueeze(-1))
    torch.testing.assert_close(rtac.losses(moved, y, noise).policy, got, rtol=0, atol=0)


def test_an_all_late_batch_has_a_zero_policy_term_and_still_trains_the_values():
    rtac, batch = agent(), make_batch()
    (noise,) = outside_noise(batch.action.shape, 1)
    timed = with_chosen(batch, torch.zeros(7))
    y = rtac.value_target(timed, noise)
    loss = rtac.losses(timed, y, noise)
    assert torch.equal(loss.policy, rtac.popart.normalize(torch.tensor(0.0)))
    assert loss.value > 0
