"""Specification of `pilotnet.explain.methods`: one protocol and one registry for every saliency method.

Every registered method is built once per model and called per batch; whatever it is, it returns
a `SaliencyResult`, leaves no hook behind even when the forward pass fails (in the spirit of
captum's tests/attr/test_hook_removal.py) and keeps each thread's maps apart on a shared model.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import typing
from pathlib import Path

import cv2
import pytest
import torch
from torch import nn

import pilotnet
from pilotnet.errors import PilotNetError
from pilotnet.explain.methods import (
    LABELS,
    REGISTRY,
    GradCam,
    IntegratedGradients,
    SaliencyMethod,
    compute_saliency,
    method_spec,
)
from pilotnet.explain.saliency import SaliencyResult, grad_cam
from pilotnet.explain.shift import shift_test
from pilotnet.explain.visualbackprop import normalize_per_image, visual_backprop
from pilotnet.model.checkpoint import load_model
from pilotnet.model.network import PilotNet
from pilotnet.model.preprocess import to_network_input
from pilotnet.options import (
    AXES,
    FILLS,
    METHODS,
    SIGNS,
    Axis,
    ChoiceError,
    Fill,
    Method,
    Sign,
    check_choice,
)

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "static" / "demo_road.jpg"


def seeded_pilotnet(seed: int = 0) -> PilotNet:
    torch.manual_seed(seed)
    model = PilotNet().eval()
    for m in model.features:
        if isinstance(m, nn.Conv2d):
            nn.init.constant_(m.bias, 0.05)  # every layer has live units
    return model


def hooked_chain(seed: int = 8) -> nn.Sequential:
    """A Conv2d + ReLU chain that is not a PilotNet, so VisualBackProp goes through hooks too."""
    torch.manual_seed(seed)
    model = nn.Sequential(
        nn.Conv2d(3, 4, 3, 2),
        nn.ReLU(),
        nn.Conv2d(4, 4, 3, 1),
        nn.ReLU(),
        nn.Flatten(),
        nn.Linear(4 * 6 * 8, 1),
    )
    for m in model:
        if isinstance(m, nn.Conv2d):
            nn.init.constant_(m.bias, 0.1)
    return model.eval()


def chain_input(batch: int = 2, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(batch, 3, 17, 21, generator=g)  # -> (8, 10) -> (6, 8) feature maps


def all_hooks(model: nn.Module) -> int:
    return sum(
        len(m._forward_hooks)
        + len(m._forward_pre_hooks)
        + len(m._backward_hooks)
        + len(getattr(m, "_backward_pre_hooks", {}))
        for m in model.modules()
    )


def test_the_registry_names_exactly_the_command_lines_methods():
    """REGISTRY's keys are options.METHODS (the torch-free list the CLI offers), in order, and
    each entry's class carries its own name; every method has a distinct label for people."""
    assert tuple(REGISTRY) == METHODS == typing.get_args(Method)
    for name, spec in REGISTRY.items():
        assert spec.name == name == spec.cls.name
    assert LABELS == {
        "visualbackprop": "VisualBackProp",
        "gradient": "Gradient",
        "gradcam": "Grad-CAM",
        "integrated_gradients": "Integrated gradients",
    }
    from pilotnet.explain import REGISTRY as exported

    assert pilotnet.METHODS == METHODS and exported is REGISTRY


def test_the_value_sets_are_literal_types():
    """Methods, signs, fills and axes: each tuple is its Literal type's values."""
    assert SIGNS == typing.get_args(Sign) == ("abs", "positive", "negative")
    assert FILLS == typing.get_args(Fill) == ("inpaint", "original", "black")
    assert AXES == typing.get_args(Axis) == ("x", "y")
    from pilotnet.logs.steering import STEERING_UNITS, SteeringUnit

    assert STEERING_UNITS == typing.get_args(SteeringUnit)
    assert "1/m" in STEERING_UNITS


@pytest.mark.parametrize("name", METHODS)
def test_a_method_built_once_explains_batch_after_batch(name):
    """cls(model) once, then attribute() per batch: the same result as compute_saliency each time."""
    model = seeded_pilotnet()
    method: SaliencyMethod = REGISTRY[name].cls(model)
    if isinstance(method, IntegratedGradients):
        method = IntegratedGradients(model, steps=4)  # the steps do not change the contract
    g = torch.Generator().manual_seed(2)
    for batch in (1, 3, 1):
        x = torch.rand(batch, 3, 66, 200, generator=g) * 255
        r = method.attribute(x)
        assert isinstance(r, SaliencyResult) and r.method == name
        assert r.mask.shape == (batch, 1, 66, 200)
        flat = r.mask.flatten(1)
        assert torch.all(flat.amin(1) == 0) and torch.allclose(flat.amax(1), torch.ones(batch))
        with torch.no_grad():
            torch.testing.assert_close(r.output, model(x), rtol=1e-5, atol=1e-6)
        if name != "integrated_gradients":  # compute_saliency uses the default steps
            again = compute_saliency(model, x, name)
            torch.testing.assert_close(r.mask, again.mask, rtol=0, atol=0)


def convtranspose_vbp(model: PilotNet, x: torch.Tensor) -> torch.Tensor:
    """An independent VisualBackProp in float64: ConvTranspose2d with ones onto each layer below."""
    feats: list[torch.Tensor] = []
    relus = [m for m in model.features if isinstance(m, nn.ReLU)]
    convs = [m for m in model.features if isinstance(m, nn.Conv2d)]
    hooks = [r.register_forward_hook(lambda m, i, o: feats.append(o.double())) for r in relus]
    try:
        with torch.no_grad():
            model(x)
    finally:
        for h in hooks:
            h.remove()
    averaged = [f.mean(1, keepdim=True) for f in feats]
    below = [tuple(x.shape[-2:])] + [tuple(a.shape[-2:]) for a in averaged[:-1]]
    m = averaged[-1]
    for i in range(len(averaged) - 1, -1, -1):
        conv = convs[i]
        natural = [(m.shape[-2 + d] - 1) * conv.stride[d] + conv.kernel_size[d] for d in (0, 1)]
        pad = tuple(below[i][d] - natural[d] for d in (0, 1))
        ones = torch.ones(1, 1, *conv.kernel_size, dtype=torch.float64)
        m = nn.functional.conv_transpose2d(m, ones, stride=conv.stride, output_padding=pad)
        if i > 0:
            m = m * averaged[i - 1]
    return normalize_per_image(m)


def test_visualbackprop_on_the_shipped_model_is_the_functions_mask_exactly():
    """On the shipped model and the bundled road photo: the registry's VisualBackProp gives
    visual_backprop's mask to the bit, and both agree with a float64 ConvTranspose2d reference."""
    model = load_model(None)
    frame = cv2.cvtColor(cv2.imread(str(DEMO)), cv2.COLOR_BGR2RGB)
    frames = [frame, frame[:, ::-1].copy(), cv2.GaussianBlur(frame, (9, 9), 3)]
    x = to_network_input(frames, model.roi)  # (3, 3, 66, 200)
    vbp = REGISTRY["visualbackprop"].cls(model)
    for batch in (x[:1], x):
        expected = visual_backprop(model, batch)
        got = vbp.attribute(batch)
        assert torch.equal(got.mask, expected.mask) and torch.equal(got.output, expected.output)
        assert torch.equal(got.raw, expected.intermediate[0])
        assert torch.equal(compute_saliency(model, batch).mask, expected.mask)
        reference = convtranspose_vbp(model, batch)
        torch.testing.assert_close(got.mask.double(), reference, rtol=1e-4, atol=1e-5)


def test_gradcam_keeps_the_layer_it_was_given():
    """GradCam(model, layer) explains that layer: the raw map has its size, as grad_cam's does."""
    model, x = seeded_pilotnet(), torch.rand(2, 3, 66, 200) * 255
    layer = model.features[5]  # conv3's ReLU: 5x22
    r = GradCam(model, layer).attribute(x, "positive")
    assert r.raw.shape == (2, 1, 5, 22)
    torch.testing.assert_close(r.mask, grad_cam(model, x, "positive", layer).mask, rtol=0, atol=0)
    assert GradCam(model).layer is model.features[-1]


class FailingAt(nn.Module):
    """Raises on the way through when armed: a forward pass that fails midway."""

    def __init__(self) -> None:
        super().__init__()
        self.armed = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.armed:
            raise RuntimeError("forward failed")
        return x


def failing_chain(where: int) -> tuple[nn.Sequential, FailingAt]:
    """hooked_chain with a FailingAt inserted before layer `where` (2: mid-features, 4: head)."""
    layers = list(hooked_chain())
    fail = FailingAt()
    return nn.Sequential(*layers[:where], fail, *layers[where:]).eval(), fail


@pytest.mark.parametrize("where", [2, 4, 6], ids=["mid-features", "before-head", "after-head"])
@pytest.mark.parametrize("name", METHODS)
def test_no_method_leaves_a_hook_when_the_forward_pass_fails(name, where):
    """Every registered method, failing early or late in the pass: the error reaches the caller,
    no hook stays on any module, the user's own hook is still there, and the method then works."""
    model, fail = failing_chain(where)
    own = model[0].register_forward_hook(lambda _m, _i, _o: None)
    method = REGISTRY[name].cls(model)
    fail.armed = True
    with pytest.raises(RuntimeError, match="forward failed"):
        method.attribute(chain_input())
    assert all_hooks(model) == 1 and len(model[0]._forward_hooks) == 1
    fail.armed = False
    assert method.attribute(chain_input()).mask.shape == (2, 1, 17, 21)
    own.remove()
    assert all_hooks(model) == 0


@pytest.mark.parametrize("name", METHODS)
def test_a_failing_pilotnet_head_leaves_no_hook(name):
    """PilotNet with a hook of its own (VisualBackProp then takes the hook path) and a head that fails
    on a wrong input size: no hook of the method's stays."""
    model = seeded_pilotnet()
    own = model.register_forward_hook(lambda _m, _i, _o: None)
    with pytest.raises(RuntimeError):
        REGISTRY[name].cls(model).attribute(torch.zeros(1, 3, 70, 210))
    assert all_hooks(model) == 1
    own.remove()


@pytest.mark.parametrize("name", METHODS)
def test_threads_sharing_one_model_and_one_method_get_their_own_maps(name):
    """One method object on one model, four threads, each its own batch: every mask is that
    batch's mask computed alone (the hooks keep only their own thread's layer outputs)."""
    model = hooked_chain()
    method = REGISTRY[name].cls(model)
    if isinstance(method, IntegratedGradients):
        method = IntegratedGradients(model, steps=4)
    inputs = [chain_input(2, seed) for seed in range(4)]
    expected = [method.attribute(x).mask for x in inputs]
    got: dict[int, list[torch.Tensor]] = {i: [] for i in range(len(inputs))}
    errors: list[BaseException] = []

    def work(i: int) -> None:
        try:
            for _ in range(10):
                got[i].append(method.attribute(inputs[i]).mask)
        except BaseException as e:  # surfaced below: a thread's exception is otherwise lost
            errors.append(e)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(inputs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    for i, masks in got.items():
        assert len(masks) == 10
        for mask in masks:
            torch.testing.assert_close(mask, expected[i])
    assert all_hooks(model) == 0


def test_a_value_outside_its_set_is_one_clear_error():
    """ChoiceError is a PilotNetError (the CLI prints one line) and a ValueError (library callers),
    and names what was wrong and every allowed value."""
    with pytest.raises(ChoiceError) as e:
        check_choice("diagonal", AXES, "axis")
    assert str(e.value) == "axis must be one of x, y, not 'diagonal'"
    assert isinstance(e.value, PilotNetError) and isinstance(e.value, ValueError)
    with pytest.raises(ChoiceError, match="not None"):
        check_choice(None, AXES, "axis")
    assert check_choice("y", AXES, "axis") == "y"


def test_public_entries_refuse_unknown_values():
    """method_spec, compute_saliency, a method's attribute and shift_test name the allowed values."""
    model, x = seeded_pilotnet(), torch.rand(1, 3, 66, 200) * 255
    with pytest.raises(
        ChoiceError, match="visualbackprop, gradient, gradcam, integrated_gradients"
    ):
        method_spec("lrp")
    with pytest.raises(ChoiceError, match="saliency method"):
        compute_saliency(model, x, "lrp")  # type: ignore[arg-type]
    for name in METHODS:
        with pytest.raises(ChoiceError, match="sign must be one of abs, positive, negative"):
            REGISTRY[name].cls(model).attribute(x, "both")  # type: ignore[arg-type]
    frame = cv2.resize(cv2.imread(str(DEMO)), (320, 180))
    for kwargs, needle in [
        ({"method": "lrp"}, "method must be one of"),
        ({"sign": "both"}, "sign must be one of"),
        ({"fill": "blur"}, "fill must be one of inpaint, original, black"),
        ({"axis": "z"}, "axis must be one of x, y"),
    ]:
        with pytest.raises(ChoiceError, match=needle):
            shift_test(model, frame, shifts=[0], **kwargs)


def test_the_command_lines_names_load_without_torch():
    """pilotnet.options (the CLI's methods, fills, axes and their checks) imports no torch."""
    code = "import sys, pilotnet.options; print('torch' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"
