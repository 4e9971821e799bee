"""Where the parts of a real-time observation lie (owned by the wrappers, read by agents).

A wrapper that augments observations exposes an :class:`ObservationLayout` as its
``observation_layout`` attribute; agents read it with
``env.get_wrapper_attr("observation_layout")`` (Gymnasium 1.x does not forward attributes)
and store :meth:`ObservationLayout.to_dict` in their checkpoints, so that e.g. RTAC can build
the next augmented state ``(s_{t+1}, ã)`` without hard-coded offsets.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal


@dataclass(frozen=True)
class ObservationLayout:
    """Slices of the flat observation vector, valid for numpy arrays and torch tensors.

    Slices index the last axis, so ``obs[..., layout.state]`` works on one observation
    ``(size,)`` and on a batch ``(B, size)`` alike.

    Attributes:
        form: ``"flat"`` (one float32 vector) or ``"dict"`` (``{"observation", "action"}``,
            or a Dict state's own keys and ``"action"``).
            In the dict form ``state``/``action`` slice the flattened sub-observations.
        state: slice of the (flattened, Discrete one-hot) environment state ``s``.
        action: slice of all pending actions ``a`` (``num_actions * action_dim`` entries,
            oldest first).
        action_dim: width of one (flattened) action.
        num_actions: number of pending actions: 1 for ``RealTimeMDP``, ``k`` for
            ``ActionDelay(k)``.
        size: total width of the flat observation.
    """

    form: Literal["flat", "dict"]
    state: slice
    action: slice
    action_dim: int
    num_actions: int
    size: int

    @classmethod
    def from_dims(
        cls, form: Literal["flat", "dict"], state_dim: int, action_dim: int, num_actions: int
    ) -> ObservationLayout:
        """The layout of ``s ⊕ a_1 ⊕ … ⊕ a_num_actions`` (state first, oldest action next)."""
        size = state_dim + num_actions * action_dim
        return cls(
            form=form,
            state=slice(0, state_dim),
            action=slice(state_dim, size),
            action_dim=action_dim,
            num_actions=num_actions,
            size=size,
        )

    def next_action(self, index: int = 0) -> slice:
        """Slice of pending action ``index`` (0 = the oldest, applied at the next step)."""
        if not 0 <= index < self.num_actions:
            raise ValueError(f"index must be in [0, {self.num_actions}), got {index!r}")
        start = self.action.start + index * self.action_dim
        return slice(start, start + self.action_dim)

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON- and ``torch.load(weights_only=True)``-safe form."""
        return {
            "form": self.form,
            "state": [self.state.start, self.state.stop],
            "action": [self.action.start, self.action.stop],
            "action_dim": self.action_dim,
            "num_actions": self.num_actions,
            "size": self.size,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ObservationLayout:
        """Inverse of :meth:`to_dict`."""
        return cls(
            form=data["form"],
            state=slice(*data["state"]),
            action=slice(*data["action"]),
            action_dim=int(data["action_dim"]),
            num_actions=int(data["num_actions"]),
            size=int(data["size"]),
        )
