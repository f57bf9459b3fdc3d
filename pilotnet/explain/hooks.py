"""Forward hooks that collect what chosen layers output in this thread's pass, and always go away."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import torch
from torch import nn


def _same(x: torch.Tensor) -> torch.Tensor:
    return x


@contextmanager
def layer_outputs(
    modules: Sequence[nn.Module], keep: Callable[[torch.Tensor], torch.Tensor] = _same
) -> Iterator[list[torch.Tensor]]:
    """A list that collects `keep(output)` of every forward call of `modules`, in call order.

    Hooks fire for every thread's forward pass of a shared module, so only the outputs of passes
    run by the thread that entered the block are kept: two threads explaining one model (the
    explorer's tabs) never mix their maps. The hooks are removed when the block ends, also when
    the forward pass (or registering a later hook) raises.
    """
    outputs: list[torch.Tensor] = []
    caller = threading.get_ident()

    def hook(_module: nn.Module, _inputs: tuple, out: torch.Tensor) -> None:
        if threading.get_ident() == caller:
            outputs.append(keep(out))

    handles = []
    try:
        for m in modules:
            handles.append(m.register_forward_hook(hook))
        yield outputs
    finally:
        for h in handles:
            h.remove()
