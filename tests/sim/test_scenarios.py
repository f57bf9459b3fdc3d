"""Scenario worlds: what the seed draws, and what a driver can tell from the image."""

from pilotnet.sim.scenarios import make_world


def test_an_unmarked_mixed_random_road_has_no_lane_on_the_right_of_the_car():
    """Without paint the middle of three lanes looks like the right of three, so the driver
    keeps right; the road keeps its width (the lanes move to the left)."""
    unmarked = [make_world("mixed-random", s, 200.0).style for s in range(400)]
    unmarked = [st for st in unmarked if not st.markings]
    assert len(unmarked) > 50  # a quarter of the draws have no markings
    assert all(st.lanes_right == 0 for st in unmarked)
    assert {st.lanes_left for st in unmarked} == {0, 1, 2}


def test_marked_mixed_random_roads_still_put_lanes_on_the_right():
    marked = [make_world("mixed-random", s, 200.0).style for s in range(200)]
    assert any(st.markings and st.lanes_right > 0 for st in marked)
