"""The scenarios' worlds: what each draws from its seed."""

from __future__ import annotations

import pytest

pytest.importorskip("pilotnet.sim.render")

from pilotnet.sim.scenarios import make_world  # noqa: E402


def test_an_unmarked_mixed_random_road_puts_the_car_in_its_rightmost_lane():
    """Without paint the middle of three lanes looks like the right of three: the label would
    contradict the image, so the driver keeps right there. Marked roads still draw lanes on
    either side, and unmarked ones keep their width (two and three lanes, all to the left)."""
    worlds = [make_world("mixed-random", seed, 120.0).style for seed in range(200)]
    unmarked = [s for s in worlds if not s.markings]
    marked = [s for s in worlds if s.markings]
    assert len(unmarked) > 20 and all(s.lanes_right == 0 for s in unmarked)
    assert {1 + s.lanes_left for s in unmarked} == {1, 2, 3}
    assert any(s.lanes_right > 0 for s in marked)
