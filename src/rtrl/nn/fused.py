"""One autograd node per MLP, its matrix products through oneDNN on CPU (docs/design.md, "Speed").

An update of SAC or RTAC is mostly float32 matrix products of 256-row batches. PyTorch sends
those to MKL, whose AVX-512 kernels run on Intel CPUs only: on AMD CPUs (Zen 4, Zen 5) it
takes its AVX2 path, about half of what the core can do. oneDNN, which PyTorch also ships,
picks its kernels from the CPU's features, not its vendor; its fp32 kernels are plain IEEE
float32 products with float32 accumulation (no reduced precision), so a result differs
from MKL's by the rounding of a different summation order only (relative 1e-7), as MKL's
own AVX2 and AVX-512 kernels differ from each other.

:func:`ensemble_mlp` runs a stack of affine layers with ReLU between them (an
:class:`~rtrl.nn.EnsembleMLP`, or an actor's ``nn.Linear`` layers as an ensemble of one)
as one :class:`torch.autograd.Function` with a hand-written backward:

- forward: per member and layer one ``y = relu(x W + b)`` (bias and ReLU fused into the
  product by oneDNN);
- backward: per member and layer the ReLU mask, ``∂W = xᵀ g``, ``∂b = Σ g`` and
  ``∂x = g Wᵀ``; the products of parameters that need no gradient (``frozen``, a target
  network) are skipped, and so is ``∂x`` of the first layer unless the input needs it.

It is used for float32 CPU tensors outside autocast when oneDNN is available and
:func:`enabled` says so (``RTRL_FUSED=0`` in the environment, or :func:`fused_kernels`,
turns it off); everything else (float64, bf16 autocast, CUDA) takes the
reference path of :mod:`rtrl.nn.networks`. Products with an inner or output width under
``MIN_WIDTH`` go to ``torch.mm``, where oneDNN was not faster (value heads, a 12-wide
policy head), and so do float64 products (which is how the tests check the hand-written
backward exactly).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from typing import Any

import torch

MIN_WIDTH = 16
"""Narrowest inner or output width sent to oneDNN; narrower products use ``torch.mm``."""

ENV_SWITCH = "RTRL_FUSED"
"""Set to ``0`` to run every MLP on the reference path (read once, at import)."""

_STATE = {"enabled": os.environ.get(ENV_SWITCH, "1") != "0"}


def _onednn_linear() -> Any:
    """``torch.ops.mkldnn._linear_pointwise`` if this PyTorch build has it, else None."""
    if not torch.backends.mkldnn.is_available():
        return None
    try:
        return torch.ops.mkldnn._linear_pointwise
    except (AttributeError, RuntimeError):
        return None


_LINEAR = _onednn_linear()


def available() -> bool:
    """Whether this PyTorch build offers oneDNN's fp32 linear kernel."""
    return _LINEAR is not None


def enabled() -> bool:
    """Whether float32 CPU MLPs take the fused path (on by default where available)."""
    return _STATE["enabled"] and available()


@contextlib.contextmanager
def fused_kernels(on: bool) -> Iterator[None]:
    """Within the block, float32 CPU MLPs take the fused path if ``on``, else the reference
    one (``torch.baddbmm`` through autograd); for tests and same-process A/B timings."""
    before = _STATE["enabled"]
    _STATE["enabled"] = on
    try:
        yield
    finally:
        _STATE["enabled"] = before


def applies(x: torch.Tensor) -> bool:
    """Whether an MLP on input ``x`` takes the fused path now."""
    return (
        x.dtype == torch.float32
        and x.device.type == "cpu"
        and not torch.is_autocast_enabled("cpu")
        and enabled()
    )


def affine(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor | None, relu: bool) -> torch.Tensor:
    """``relu?(x @ w + b)``: ``x`` ``(B, in)``, ``w`` ``(in, out)`` (any strides), ``b`` ``(out,)``
    or None."""
    if _LINEAR is not None and min(w.shape) >= MIN_WIDTH and x.dtype == torch.float32:
        return _LINEAR(x, w.t(), b, "relu" if relu else "none", [], "")
    y = torch.mm(x, w) if b is None else torch.addmm(b, x, w)
    return y.relu_() if relu else y


def matmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b`` for 2-D ``a`` ``(m, k)`` and ``b`` ``(k, n)``."""
    return affine(a, b, None, relu=False)


def _member_inputs(x: torch.Tensor, members: int) -> list[torch.Tensor]:
    return [x if x.dim() == 2 else x[e] for e in range(members)]


def _forward(
    x: torch.Tensor,
    weights: Sequence[torch.Tensor],
    biases: Sequence[torch.Tensor],
    relu_last: bool,
) -> list[list[torch.Tensor]]:
    """Every layer's per-member outputs, the input first: ``[[x_e], [h1_e], …]``."""
    members, last = weights[0].shape[0], len(weights) - 1
    outputs = [_member_inputs(x, members)]
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        relu = i < last or relu_last
        outputs.append([affine(h, w[e], b[e, 0], relu) for e, h in enumerate(outputs[-1])])
    return outputs


class _EnsembleMLPFunction(torch.autograd.Function):
    """``ensemble_mlp``'s autograd node: inputs ``x, relu_last, w0, b0, w1, b1, …``."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, relu_last: bool, *params: torch.Tensor) -> torch.Tensor:
        weights, biases = params[0::2], params[1::2]
        outputs = _forward(x, weights, biases, relu_last)
        ctx.relu_last, ctx.layers, ctx.members = relu_last, len(weights), weights[0].shape[0]
        ctx.shared_input = x.dim() == 2
        ctx.save_for_backward(x, *params, *[h for layer in outputs[1:] for h in layer])
        return torch.stack(outputs[-1])

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        saved, layers, members = ctx.saved_tensors, ctx.layers, ctx.members
        x, params, flat = saved[0], saved[1 : 1 + 2 * layers], saved[1 + 2 * layers :]
        outputs = [_member_inputs(x, members)]
        outputs += [list(flat[i * members : (i + 1) * members]) for i in range(layers)]
        needs = ctx.needs_input_grad
        grads: list[torch.Tensor | None] = [None] * (2 * layers)
        g = [grad[e] for e in range(members)]
        for i in reversed(range(layers)):
            inputs, out = outputs[i], outputs[i + 1]
            if i < layers - 1 or ctx.relu_last:
                g = [torch.ops.aten.threshold_backward(ge, out[e], 0) for e, ge in enumerate(g)]
            if needs[2 + 2 * i]:
                grads[2 * i] = torch.stack([matmul(inputs[e].t(), ge) for e, ge in enumerate(g)])
            if needs[3 + 2 * i]:
                grads[2 * i + 1] = torch.stack([ge.sum(0, keepdim=True) for ge in g])
            if i > 0 or needs[0]:
                w = params[2 * i]
                g = [matmul(ge, w[e].t()) for e, ge in enumerate(g)]
        grad_x = None
        if needs[0]:
            grad_x = torch.stack(g) if not ctx.shared_input else torch.stack(g).sum(0)
        return (grad_x, None, *grads)


def ensemble_mlp(
    x: torch.Tensor,
    weights: Sequence[torch.Tensor],
    biases: Sequence[torch.Tensor],
    relu_last: bool,
) -> torch.Tensor:
    """``E`` MLPs on ``x`` as one autograd node (call only where :func:`applies` is true).

    Args:
        x: ``(B, in)`` shared by all members, or ``(E, B, in)``.
        weights: per layer ``(E, in, out)`` (any strides: views of ``nn.Linear`` weights
            transposed are fine).
        biases: per layer ``(E, 1, out)``.
        relu_last: apply ReLU after the last layer too (a trunk).

    Returns:
        ``(E, B, out)``. Parameters passed detached get no gradient, and their products
        are not computed.
    """
    if not torch.is_grad_enabled():  # no graph: the kernels alone
        return torch.stack(_forward(x, weights, biases, relu_last)[-1])
    params = [t for pair in zip(weights, biases, strict=True) for t in pair]
    out: torch.Tensor = _EnsembleMLPFunction.apply(x, relu_last, *params)
    return out
