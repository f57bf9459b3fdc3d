"""Specification of `pilotnet.explain.hooks.layer_outputs`: this thread's outputs, hooks always removed."""

from __future__ import annotations

import threading

import pytest
import torch
from torch import nn

from pilotnet.explain.hooks import layer_outputs


def hook_count(model: nn.Module) -> int:
    return sum(len(m._forward_hooks) for m in model.modules())


def chain() -> nn.Sequential:
    torch.manual_seed(0)
    return nn.Sequential(nn.Conv2d(1, 2, 3), nn.ReLU(), nn.Conv2d(2, 2, 3), nn.ReLU())


def test_outputs_of_the_chosen_layers_in_call_order_through_keep():
    """Each chosen module's output, after `keep`, in the order the forward pass ran them."""
    model, x = chain(), torch.rand(1, 1, 9, 9)
    with layer_outputs([model[3], model[1]], lambda t: t.sum(1)) as outs:
        model(x)
    expected_1 = model[1](model[0](x))
    expected_3 = model[3](model[2](expected_1))
    assert len(outs) == 2
    torch.testing.assert_close(outs[0], expected_1.sum(1))
    torch.testing.assert_close(outs[1], expected_3.sum(1))
    assert hook_count(model) == 0


def test_hooks_are_removed_when_the_block_raises():
    """An error inside the block (a failing forward pass) still removes every hook."""
    model = chain()
    with pytest.raises(RuntimeError):
        with layer_outputs([model[1], model[3]]):
            model(torch.rand(1, 5, 9, 9))  # wrong channel count: the first conv raises
    assert hook_count(model) == 0


def test_hooks_already_registered_are_removed_when_registering_a_later_one_fails():
    """A module that cannot take a hook halfway through the list leaves no hook behind."""

    class NoHooks(nn.ReLU):
        def register_forward_hook(self, *args, **kwargs):
            raise RuntimeError("no hooks here")

    model = nn.Sequential(nn.Conv2d(1, 1, 1), nn.ReLU(), NoHooks())
    with pytest.raises(RuntimeError, match="no hooks here"):
        with layer_outputs([model[1], model[2]]):
            pass
    assert hook_count(model) == 0


def test_only_the_calling_threads_outputs_are_kept():
    """A forward pass run by another thread while the block is open is not collected."""
    model, x = chain(), torch.rand(1, 1, 9, 9)
    other_ran = threading.Event()

    def other() -> None:
        model(torch.rand(1, 1, 9, 9))
        other_ran.set()

    with layer_outputs([model[3]]) as outs:
        t = threading.Thread(target=other)
        t.start()
        t.join()
        assert other_ran.is_set() and outs == []
        model(x)
    assert len(outs) == 1
    torch.testing.assert_close(outs[0], model(x))
