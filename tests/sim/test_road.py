"""Road geometry: curvature integrates to the right curve; road coordinates round-trip."""

import numpy as np

from pilotnet.sim.road import Centreline, smooth_curvature_profile


def test_constant_curvature_is_a_circle():
    """kappa = 1/50 for 100 m: every sample lies 50 m from the centre (0, 50), heading = s / R."""
    R, ds = 50.0, 0.25
    s = np.arange(0, 100 + ds / 2, ds)
    cl = Centreline.from_curvature(np.full(len(s), 1 / R), ds)
    np.testing.assert_allclose(np.hypot(cl.x, cl.y - R), R, atol=1e-9)
    np.testing.assert_allclose(cl.heading, s / R, atol=1e-12)
    # Positive curvature turns left: the road bends toward +y.
    assert cl.y[-1] > 0


def test_road_coordinates_round_trip():
    rng = np.random.default_rng(0)
    k = smooth_curvature_profile(rng, 1500.0, 0.25)
    cl = Centreline.from_curvature(k, 0.25, 10.0, -5.0, 0.7)
    s = rng.uniform(20, 1400, 500)
    d = rng.uniform(-8, 8, 500)
    x, y, _ = cl.to_world(s, d)
    s2, d2 = cl.to_road(x, y, s + rng.uniform(-3, 3, 500))
    np.testing.assert_allclose(s2, s, atol=1e-4)
    np.testing.assert_allclose(d2, d, atol=1e-4)


def test_curvature_profile_is_smooth_and_bounded():
    rng = np.random.default_rng(3)
    ds = 0.25
    k = smooth_curvature_profile(rng, 5000.0, ds, radius_range=(60.0, 1000.0))
    assert np.abs(k).max() <= 1 / 60 + 1e-12
    assert np.abs(np.diff(k)).max() / ds < 1 / 60 / 20  # ramps of >= 25 m: no jump of the wheel
    assert (k[: int(40 / ds)] == 0).all()  # straight lead-in
    assert (k > 1 / 1000).any() and (k < -1 / 1000).any()  # curves both ways
