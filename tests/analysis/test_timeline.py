"""A whole log at a glance: sampled steering and measures, from a table or computed, and its events."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from app_helpers import sensitive_model, write_drive

from pilotnet.analysis.timeline import (
    MAX_POINTS,
    Event,
    compute_timeline,
    from_table,
    mask_centroid_x,
    sample_frames,
    table_beside,
    top_events,
)
from pilotnet.errors import PilotNetError
from pilotnet.explain.stability import correlation
from pilotnet.explain.visualbackprop import visual_backprop
from pilotnet.logs.reader import open_recording
from pilotnet.model.roi import Roi
from pilotnet.model.steering import model_input


def test_events_are_the_largest_values_with_neighbours_merged_by_hand():
    frames = np.arange(0, 100, 2)
    values = np.zeros(50)
    values[[10, 11, 12]] = [5.0, 9.0, 6.0]  # frames 20, 22, 24: one event, peak at 22
    values[40] = 7.0  # frame 80
    values[25] = 3.0  # frame 50
    events = top_events(frames, values, k=3, gap=5)
    assert events == [Event(22, 20, 24, 9.0), Event(80, 80, 80, 7.0), Event(50, 50, 50, 3.0)]


def test_events_of_a_measure_where_small_is_bad_are_its_smallest_values():
    frames = np.arange(5)
    values = np.array([0.9, np.nan, 0.1, 0.8, 0.95])
    assert [e.frame for e in top_events(frames, values, k=2, gap=1, sign=-1)] == [2, 3]
    assert top_events(frames, np.full(5, np.nan)) == []


def test_a_long_log_is_sampled_to_at_most_max_points_frames():
    assert len(sample_frames(72_000)) <= MAX_POINTS
    assert list(sample_frames(5)) == [0, 1, 2, 3, 4]


def test_the_centroid_of_a_mask_by_hand():
    m = np.zeros((2, 4))
    m[:, 3] = 1.0  # all mass in the last column, centre 3.5 / 4
    assert mask_centroid_x(m) == pytest.approx(0.875)
    assert np.isnan(mask_centroid_x(np.zeros((2, 4))))


def test_a_computed_timeline_equals_the_single_frame_functions(tmp_path):
    log = write_drive(tmp_path / "d.mcap", n=7)
    model = sensitive_model()
    roi = Roi()
    with open_recording(log) as rec:
        data = compute_timeline(rec, model, roi, np.arange(7), batch=3)
        assert data is not None and data.total == 7
        masks = []
        for f in range(7):
            frame = rec[f]
            with torch.no_grad():
                vbp = visual_backprop(model, model_input(model, frame.image, roi))
            masks.append(vbp.mask[0, 0].numpy())
            # Batched against one at a time: float32 sums in another order.
            assert data.model[f] == pytest.approx(float(vbp.output[0, 0]), abs=2e-5)
            assert data.driver[f] == pytest.approx(frame.steering)
            assert data.measures["centroid_x"][f] == pytest.approx(
                mask_centroid_x(masks[-1]), abs=1e-4
            )
        assert np.isnan(data.measures["stability"][0])
        for f in range(1, 7):
            expected = correlation(masks[f - 1], masks[f])
            assert data.measures["stability"][f] == pytest.approx(expected, abs=1e-4)
        err = np.abs(data.model - data.driver)
        np.testing.assert_allclose(data.measures["abs_error"], err)


def test_a_computed_timeline_stops_when_asked(tmp_path):
    log = write_drive(tmp_path / "d.mcap", n=4)
    with open_recording(log) as rec:
        assert (
            compute_timeline(rec, sensitive_model(), Roi(), np.arange(4), stop=lambda: True) is None
        )


def test_an_analysis_table_beside_the_log_is_read_in_frame_order(tmp_path):
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    log = write_drive(tmp_path / "d.mcap", n=3)
    table = pa.table(
        {
            "frame": [2, 0, 1],
            "steering_model": [0.3, 0.1, 0.2],
            "steering_driver": [0.0, 0.0, float("nan")],
            "stability": [0.5, float("nan"), 0.9],
        }
    )
    pq.write_table(table, tmp_path / "d.parquet")
    path = table_beside(log)
    assert path == tmp_path / "d.parquet"
    data = from_table(path, 3)
    assert list(data.frames) == [0, 1, 2] and list(data.model) == [0.1, 0.2, 0.3]
    assert data.measures["stability"][2] == 0.5
    assert data.available() == ["abs_error", "stability"]


def test_a_table_that_is_not_an_analysis_is_one_line_naming_it(tmp_path):
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    pq.write_table(pa.table({"x": [1]}), tmp_path / "other.parquet")
    with pytest.raises(PilotNetError, match="other.parquet: not an analysis table"):
        from_table(tmp_path / "other.parquet", 1)
    (tmp_path / "junk.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(PilotNetError, match="junk.parquet: not a readable Parquet table"):
        from_table(tmp_path / "junk.parquet", 1)


def test_events_never_overlap_and_each_is_shown_at_its_peak():
    rng = np.random.default_rng(0)
    frames = np.arange(0, 2000, 4)
    values = np.convolve(rng.standard_normal(500), np.ones(9) / 9, mode="same")
    events = top_events(frames, values, k=8, gap=12)
    spans = sorted((e.first, e.last) for e in events)
    assert all(a[1] < b[0] for a, b in zip(spans, spans[1:], strict=False))
    for e in events:
        inside = (frames >= e.first) & (frames <= e.last)
        assert e.value == values[inside].max() and e.first <= e.frame <= e.last
    assert [e.value for e in events] == sorted((e.value for e in events), reverse=True)


def test_the_timeline_reads_what_pilotnet_analyse_wrote_with_a_second_model(tmp_path, logs, models):
    """The two halves meet: a table `analyse --compare` wrote is the explorer's timeline."""
    import pyarrow.parquet as pq

    from pilotnet.analysis import Settings, open_job
    from pilotnet.analysis import analyse as run

    log = logs[0]
    job, m = open_job([log], str(models[0]), str(models[1]), Settings(part_frames=7, batch_size=3))
    [outcome] = run(job, m, tmp_path, workers=0)
    table = pq.read_table(outcome.table)
    assert table_beside(log, [tmp_path]) == outcome.table
    with open_recording(log) as rec:
        total = len(rec)
    data = from_table(outcome.table, total)
    np.testing.assert_array_equal(data.frames, np.arange(total))
    np.testing.assert_array_equal(data.model, table.column("steering_model").to_numpy())
    assert {"stability", "centroid_x", "compare_model", "models_output_difference"} <= set(
        data.measures
    )
    assert data.available()[:3] == ["abs_error", "stability", "centroid_x"]
