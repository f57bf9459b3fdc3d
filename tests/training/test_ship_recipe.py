"""The shipped recipe's settings reach the worlds it renders."""

from dataclasses import replace

import numpy as np

from pilotnet.training import shipped
from pilotnet.training.samples import VIEW_SHIFTED

TINY = shipped.ShipRecipe(
    train_worlds=1,
    extra_mixed_worlds=0,
    frames_per_world=3,
    shifted_views=2,
    val_worlds=0,
    road_m=200.0,
    render_width=96,
    render_height=54,
)


def _labels(recipe: shipped.ShipRecipe) -> tuple[np.ndarray, np.ndarray]:
    (job,) = shipped._jobs(recipe)
    s = shipped._world_job(job)
    shifted = s.views == VIEW_SHIFTED
    return s.labels.numpy()[~shifted], s.labels.numpy()[shifted].reshape(-1, 2)


def test_views_shifted_by_nothing_are_labelled_as_the_driven_view():
    driven, shifted = _labels(replace(TINY, view_shift_m=0.0, view_yaw_deg=0.0))
    np.testing.assert_allclose(shifted, np.repeat(driven[:, None], 2, axis=1), atol=1e-7)


def test_a_wider_view_range_gives_larger_corrections():
    driven, narrow = _labels(TINY)
    _, wide = _labels(replace(TINY, view_shift_m=3.0, view_yaw_deg=18.0))
    assert np.abs(wide - driven[:, None]).mean() > 2 * np.abs(narrow - driven[:, None]).mean()


def test_the_view_range_is_part_of_the_cache_name():
    a = shipped._cache_name(shipped._jobs(TINY)[0])
    b = shipped._cache_name(shipped._jobs(replace(TINY, view_shift_m=1.5))[0])
    assert a != b and "shift1m-yaw6deg" in a
