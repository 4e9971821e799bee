"""Adam whose step is two kernel calls: ``torch.optim.Adam(fused=True)`` without its Python.

``torch.optim.Adam.step`` spends more time in Python (gathering each parameter's state,
grouping tensors by device and dtype) than in its fused kernel for the agents' ~20
parameters: about 0.4 of 0.6 ms per SAC update on one core. :class:`FastAdam` is that same
optimiser (same class hierarchy, state and ``state_dict``, so checkpoints load either way)
whose :meth:`~FastAdam.step` keeps the state lists from one step to the next and makes the
two calls torch's fused path makes, the step-count increment and ``torch._fused_adam_``.
Any case it does not cover (the first step, a parameter without gradient, amsgrad,
maximize, a closure, a tensor ``lr``) falls back to ``torch.optim.Adam.step``; the lists are
rebuilt after ``load_state_dict`` or a new parameter group.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import torch


class FastAdam(torch.optim.Adam):
    """``torch.optim.Adam(params, lr=lr, fused=True)`` with a lean :meth:`step` (CPU, CUDA)."""

    def __init__(self, params: Iterable[torch.nn.Parameter], lr: float) -> None:
        super().__init__(params, lr=lr, fused=True)
        self._lists: list[tuple[list[torch.Tensor], ...]] | None = None

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Unpickling (a learner process, ``copy.deepcopy``): torch pickles only the
        defaults, state and groups; the state lists are rebuilt at the next step."""
        super().__setstate__(state)
        self._lists = None

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """``torch.optim.Adam.load_state_dict``; the state lists are rebuilt at the next step."""
        super().load_state_dict(state_dict)
        self._lists = None

    def add_param_group(self, param_group: dict[str, Any]) -> None:
        """``torch.optim.Adam.add_param_group``; the state lists are rebuilt at the next step."""
        super().add_param_group(param_group)
        self._lists = None

    def zero_grad(self, set_to_none: bool = True) -> None:
        """Drop every gradient (``set_to_none=False`` zeroes them, as torch does)."""
        if not set_to_none:
            super().zero_grad(set_to_none=False)
            return
        for group in self.param_groups:
            for p in group["params"]:
                p.grad = None

    @torch.no_grad()
    def step(self, closure: Callable[[], float] | None = None) -> float | None:  # type: ignore[override]
        """One Adam step over every parameter (torch's fused kernel, the same numbers)."""
        lists = self._lists if closure is None else None
        if lists is None or not self._plain():
            loss = super().step(closure)
            self._lists = self._state_lists()
            return loss
        for group, (params, avgs, squares, steps) in zip(self.param_groups, lists, strict=True):
            grads = [p.grad for p in params if p.grad is not None]
            if len(grads) != len(params):
                loss = super().step()
                self._lists = self._state_lists()
                return loss
            beta1, beta2 = group["betas"]
            torch._foreach_add_(steps, 1)
            torch._fused_adam_(
                params,
                grads,
                avgs,
                squares,
                [],
                steps,
                amsgrad=False,
                lr=group["lr"],
                beta1=beta1,
                beta2=beta2,
                weight_decay=group["weight_decay"],
                eps=group["eps"],
                maximize=False,
            )
        return None

    def _plain(self) -> bool:
        """Whether every group is the case the lean step covers."""
        return all(
            not g["amsgrad"]
            and not g["maximize"]
            and not g["differentiable"]
            and not g.get("decoupled_weight_decay", False)
            and not isinstance(g["lr"], torch.Tensor)
            and not isinstance(g["betas"][0], torch.Tensor)
            for g in self.param_groups
        )

    def _state_lists(self) -> list[tuple[list[torch.Tensor], ...]] | None:
        """Per group ``(params, exp_avgs, exp_avg_sqs, steps)``; None while any state is missing."""
        lists: list[tuple[list[torch.Tensor], ...]] = []
        for group in self.param_groups:
            params = list(group["params"])
            states = [self.state.get(p) for p in params]
            if any(not s for s in states):
                return None
            lists.append(
                (
                    params,
                    [s["exp_avg"] for s in states],  # type: ignore[index]
                    [s["exp_avg_sq"] for s in states],  # type: ignore[index]
                    [s["step"] for s in states],  # type: ignore[index]
                )
            )
        return lists
