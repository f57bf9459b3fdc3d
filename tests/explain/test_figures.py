"""Specification of the report figures: the panels they promise, the paper's colours, safe files."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch
from matplotlib.colors import to_rgba

from pilotnet.errors import PilotNetError
from pilotnet.explain import figures
from pilotnet.explain.figures import (
    CURVE_STYLE,
    NAMES,
    mask_creation_figure,
    parse_formats,
    report_figures,
    roi_panels_figure,
    salient_objects_figure,
    save_figure,
    steering_vs_shift_figure,
    write_shift_csv,
)
from pilotnet.explain.shift import shift_test
from pilotnet.explain.visualbackprop import visual_backprop
from pilotnet.model.network import PilotNet
from pilotnet.model.preprocess import Roi, crop_resize, to_network_input

MAGIC = {"png": b"\x89PNG", "pdf": b"%PDF", "svg": b"<?xml"}


def road_frame(h: int = 90, w: int = 160) -> np.ndarray:
    img = np.full((h, w, 3), (90, 90, 95), np.uint8)
    img[: h // 3] = (150, 190, 230)
    for y in range(h // 3, h):
        x = int(w * 0.2 + (y - h // 3) * 0.9)
        img[y, max(0, x - 2) : x + 2] = 255
    return img


@pytest.fixture(scope="module")
def setup():
    torch.manual_seed(0)
    model = PilotNet().eval()
    frame = road_frame()
    result = shift_test(
        model, frame, Roi(), shifts=[-6, -3, 0, 3, 6], dilation_px=6, fill="original"
    )
    return model, frame, result


def titles(fig) -> list[str]:
    return [ax.get_title() for ax in fig.axes if ax.get_title()]


def test_mask_creation_shows_every_level_top_first(setup):
    """Figure 3: averaged and intermediate map per level (conv5 first), then the input and the mask."""
    model, frame, _ = setup
    vbp = visual_backprop(model, to_network_input(frame, Roi()))
    fig = mask_creation_figure(vbp, 0, crop_resize(frame, Roi()))
    t = titles(fig)
    assert t[0].startswith("conv5 averaged") and t[1].startswith("conv5 intermediate")
    assert t[8].startswith("conv1 averaged") and "31x98" in t[8]
    assert t[-1].startswith("final mask")
    # The averaged panels show the averaged maps, not the intermediate ones.
    shown = fig.axes[0].get_images()[0].get_array()
    np.testing.assert_array_equal(shown, vbp.averaged[4][0, 0].numpy())
    assert sum(1 for ax in fig.axes if ax.get_label() == "<colorbar>") == 11


def test_salient_objects_overlays_the_frame_mask(setup):
    """Figure 4: frame with its ROI, then the mask over the frame with a colourbar."""
    _, frame, result = setup
    fig = salient_objects_figure(frame, result.mask_frame, result.roi)
    assert len(titles(fig)) == 2
    overlay = fig.axes[1].get_images()[1].get_array()
    np.testing.assert_array_equal(overlay, result.mask_frame)
    assert any(ax.get_label() == "<colorbar>" for ax in fig.axes)


def test_roi_panels_are_the_four_of_figure_7(setup):
    """Figure 7: the ROI, salient regions, dilated regions, and the Class 1-shifted test image."""
    _, frame, result = setup
    fig = roi_panels_figure(frame, result, shift=6)
    t = titles(fig)
    assert len(t) == 4
    assert "salient" in t[1] and "Class 1" in t[2] and "+6" in t[3]
    x0, y0, x1, y1 = result.roi.pixels(frame.shape[1], frame.shape[0])
    np.testing.assert_array_equal(fig.axes[0].get_images()[0].get_array(), frame[y0:y1, x0:x1])


def test_steering_plot_has_the_papers_colours_and_a_legend(setup):
    """Figure 8: blue Class 1, red Class 2, yellow/orange whole image, plotted relative to shift 0."""
    _, _, result = setup
    fig = steering_vs_shift_figure(result)
    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines() if not ln.get_label().startswith("_")}
    assert len(lines) == 3
    for name, (color, label) in CURVE_STYLE.items():
        ln = lines[label]
        assert to_rgba(ln.get_color()) == to_rgba(color)
        np.testing.assert_allclose(ln.get_ydata(), getattr(result, name) - result.output)
        np.testing.assert_array_equal(ln.get_xdata(), result.shifts)
    r, g, b, _ = to_rgba(CURVE_STYLE["whole"][0])
    assert r > 0.9 and g > 0.5 and b < 0.2  # yellow-orange
    assert ax.get_legend() is not None
    assert "pixels" in ax.get_xlabel() and "1/m" in ax.get_ylabel()


@pytest.mark.parametrize("fmt", ["png", "svg", "pdf"])
def test_save_figure_writes_real_files_and_never_clobbers(tmp_path, setup, fmt):
    """Each format starts with its magic bytes; an existing file is refused unless overwrite=True."""
    fig = steering_vs_shift_figure(setup[2])
    (path,) = save_figure(fig, tmp_path / "plot", fmt)
    assert path == tmp_path / f"plot.{fmt}"
    assert path.read_bytes()[:5].startswith(MAGIC[fmt])
    path.write_bytes(b"mine")
    with pytest.raises(PilotNetError, match=f"plot.{fmt}: already exists"):
        save_figure(fig, tmp_path / "plot", fmt)
    assert path.read_bytes() == b"mine"
    save_figure(fig, tmp_path / "plot", fmt, overwrite=True)
    assert path.read_bytes()[:5].startswith(MAGIC[fmt])
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"plot.{fmt}"]  # no temp files left


def test_csv_holds_the_plot_data(tmp_path, setup):
    """The CSV has one row per shift with the three raw steering outputs."""
    result = setup[2]
    path = write_shift_csv(result, tmp_path / "data.csv")
    rows = list(csv.reader(path.open()))
    assert rows[0] == ["shift_x_px", "class1", "class2", "whole"]
    data = np.array(rows[1:], float)
    np.testing.assert_array_equal(data[:, 0], result.shifts)
    np.testing.assert_allclose(
        data[:, 1:], np.stack([result.class1, result.class2, result.whole], 1)
    )


def test_report_writes_every_figure_and_refuses_a_second_time(tmp_path, setup, monkeypatch):
    """report_figures: four figures per format plus the CSV; rerunning needs overwrite."""
    monkeypatch.setattr(figures, "DPI", 40)  # draft resolution: this is about which files appear
    model, frame, _ = setup
    rep = report_figures(model, frame, tmp_path / "out", formats="png", shifts=[-4, 0, 4])
    names = sorted(p.name for p in rep.paths)
    assert names == sorted(
        [f"{n}.png" for n in NAMES.values()] + [f"{NAMES['steering_vs_shift']}.csv"]
    )
    assert all(p.stat().st_size > 0 for p in rep.paths)
    with pytest.raises(PilotNetError, match="already exists"):
        report_figures(model, frame, tmp_path / "out", formats="png", shifts=[0])


def test_parse_formats():
    """'png, SVG' is fine; an unknown format is refused with the choices."""
    assert parse_formats("png, SVG") == ["png", "svg"]
    with pytest.raises(ValueError, match="png, svg, pdf"):
        parse_formats("gif")


def test_the_trust_figures_draw_deletion_curves_and_the_randomisation_strip(tmp_path):
    """Both figures render for the shipped model on the demo road, and say when there is no area."""
    import dataclasses

    from pilotnet import load_model
    from pilotnet.explain.deletion import deletion_curves
    from pilotnet.explain.figures import deletion_figure, randomisation_figure, save_figure
    from pilotnet.explain.saliency import compute_saliency
    from pilotnet.explain.sanity import cascading_randomisation

    model = load_model()
    x = to_network_input([road_frame(180, 320)], model.roi)
    mask = compute_saliency(model, x, "visualbackprop").mask[0, 0]
    curves = deletion_curves(model, x, mask, steps=10, random_orders=1)
    fig = deletion_figure(curves, "visualbackprop")
    assert "area" in fig.axes[0].get_title() and len(fig.axes[0].lines) == 2
    flat = dataclasses.replace(curves, baseline_output=curves.output)
    assert "barely moves" in deletion_figure(flat)._suptitle.get_text()
    strip = randomisation_figure(
        [cascading_randomisation(model, x, m) for m in ("visualbackprop", "gradient")], steps=3
    )
    assert len(strip.axes) == 2 * 4
    (out,) = save_figure(strip, tmp_path / "strip")
    assert out.name == "strip.png" and out.stat().st_size > 1000


def test_figure_3_names_a_models_own_levels_pooling_included():
    from torch import nn

    from pilotnet.explain.visualbackprop import level_names

    torch.manual_seed(0)
    model = nn.Sequential(
        nn.Conv2d(3, 4, 3),
        nn.ReLU(),
        nn.MaxPool2d(2),
        nn.Conv2d(4, 4, 3),
        nn.ReLU(),
        nn.Flatten(),
        nn.LazyLinear(1),
    )
    x = torch.rand(1, 3, 20, 24) * 255
    model(x)
    names = level_names(model)
    assert names == ("conv1", "pool1", "conv2")
    fig = mask_creation_figure(visual_backprop(model, x), 0, None, names)
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert titles[:2] == ["conv2 averaged feature maps (7x9)", "conv2 intermediate mask (7x9)"]
    assert any(t.startswith("pool1 ") for t in titles)
