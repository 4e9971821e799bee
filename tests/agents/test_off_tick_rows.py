"""Rows of a ``ticks`` column other than 1 (a self-moving world's step after an overrun:
docs/realtime.md, "Overruns") weigh nothing in any loss nor in Pop-Art's statistics: the
loss terms equal those of the batch without them, exactly."""

from __future__ import annotations

import pytest
import torch

from rtrl.agents import RTAC, SAC
from rtrl.agents.weights import one_tick, tick_weights
from rtrl.buffers.batch import Batch
from tests.agents.agent_testlib import (
    action_space,
    make_batch,
    obs_space,
    outside_noise,
    rtac_config,
    rtmdp_layout,
    sac_config,
)

TICKS = [1, 0, 1, 2, 1, 1, 0]  # make_batch's 7 rows: 3 off-tick
KEPT = torch.tensor([i for i, t in enumerate(TICKS) if t == 1])


def with_ticks(batch: Batch, chosen: list[float] | None = None) -> Batch:
    extras = {"ticks": torch.tensor(TICKS, dtype=torch.int32)}
    if chosen is not None:
        extras["chosen"] = torch.tensor(chosen)
    return batch._replace(extras=extras)


def rows(batch: Batch, index: torch.Tensor) -> Batch:
    return batch.map(lambda t: t[index])


def agents() -> list[SAC | RTAC]:
    return [
        SAC(sac_config(), obs_space(), action_space(), seed=4),
        SAC(sac_config(auto_entropy=True), obs_space(), action_space(), seed=4),
        RTAC(rtac_config(), obs_space(), action_space(), rtmdp_layout(), seed=4),
        RTAC(rtac_config(separate=True), obs_space(), action_space(), rtmdp_layout(), seed=4),
    ]


def terms(loss: object) -> dict[str, torch.Tensor]:
    return {
        name: value
        for name, value in loss._asdict().items()  # type: ignore[attr-defined]
        if isinstance(value, torch.Tensor) and value.dim() == 0
    }


@pytest.mark.parametrize(
    "index", range(4), ids=["sac", "sac-auto-entropy", "rtac", "rtac-separate"]
)
def test_loss_terms_are_those_of_the_batch_without_the_off_tick_rows(index: int) -> None:
    agent = agents()[index]
    batch = with_ticks(make_batch())
    noise = outside_noise(torch.Size((7, 1)), 1)[0]
    y = 2.0 + torch.randn(7, generator=torch.Generator().manual_seed(3))
    weighted = terms(agent.losses(batch, y, noise))
    kept = terms(agent.losses(rows(make_batch(), KEPT), y[KEPT], noise[KEPT]))
    assert set(weighted) == set(kept)
    assert len(weighted) >= 2
    for name in kept:
        torch.testing.assert_close(weighted[name], kept[name], rtol=1e-6, atol=1e-6)
    everything = terms(agent.losses(make_batch(), y, noise))  # without the column: all rows
    assert any(not torch.allclose(everything[n], kept[n]) for n in kept)


def test_late_and_off_tick_rows_are_both_left_out_of_rtac_s_policy_loss() -> None:
    agent = agents()[2]
    chosen = [1.0, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0]
    batch = with_ticks(make_batch(), chosen)
    noise = outside_noise(torch.Size((7, 1)), 1)[0]
    y = torch.randn(7, generator=torch.Generator().manual_seed(3))
    both = [i for i in range(7) if TICKS[i] == 1 and chosen[i] == 1.0]  # rows 0, 4
    loss = agent.losses(batch, y, noise)
    plain = make_batch()
    alone = agent.losses(rows(plain, torch.tensor(both)), y[both], noise[both])
    torch.testing.assert_close(loss.policy, alone.policy, rtol=1e-6, atol=1e-6)


def test_pop_art_sees_only_the_one_tick_targets() -> None:
    batch = with_ticks(make_batch())
    y = torch.arange(7.0)
    assert one_tick(y, tick_weights(batch)).tolist() == [0.0, 2.0, 4.0, 5.0]
    assert one_tick(y, None) is y
    assert tick_weights(make_batch()) is None
    none = batch._replace(extras={"ticks": torch.zeros(7, dtype=torch.int32)})
    assert one_tick(y, tick_weights(none)) is y  # no one-tick row at all: all of them
    for index in (0, 2):
        agent, fresh = agents()[index], agents()[index]
        agent.update(batch)
        fresh.update(make_batch())
        assert float(agent.popart.mean) != pytest.approx(float(fresh.popart.mean))
