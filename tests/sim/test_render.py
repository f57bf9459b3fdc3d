"""The renderer draws what the world holds where the camera model says it is, with matching labels."""

import numpy as np
import pytest

from pilotnet.sim.camera import Camera
from pilotnet.sim.labels import Label
from pilotnet.sim.render import Renderer
from pilotnet.sim.road import Centreline
from pilotnet.sim.scenarios import make_world
from pilotnet.sim.world import WHITE, Lighting, Marking, RoadStyle, Thing, World

CAM = Camera(width=320, height=180)


def straight_world(markings=(Marking(-1.75, "solid", WHITE), Marking(1.75, "solid", WHITE)), **kw):
    ds = 0.25
    cl = Centreline.from_curvature(np.zeros(int(800 / ds) + 1), ds)
    style = RoadStyle(lane_width=3.5, lanes_left=1, markings=markings, shoulder_m=0.5, edge="curb")
    return World(cl, style, Lighting(shadow=0.0), **kw)


def expected_column(cam, x, d):
    uv, _ = cam.project(np.array([[x, d, 0.0]]))
    return uv[0, 0]


@pytest.fixture(scope="module")
def straight():
    world = straight_world()
    return world, Renderer(world, CAM, noise=False)


def test_markings_land_where_the_camera_model_projects_them(straight):
    """On a straight road, the lane lines' labels sit at the columns a projection of d = +-1.75 gives."""
    world, r = straight
    res = r.render(world.pose(100.0), 100.0)
    X, _, _ = CAM.ground_points()
    for v in (110, 140, 170):
        x = X[v, 0]
        for d in (-1.75, 1.75):
            u = int(round(expected_column(CAM, x, d)))
            assert res.labels[v, u] == Label.LANE_MARKING, (v, u, d)
        u_mid = int(round(expected_column(CAM, x, 0.0)))
        assert res.labels[v, u_mid] == Label.ROAD
        # Markings are brighter than the asphalt beside them.
        u_line = int(round(expected_column(CAM, x, 1.75)))
        assert res.image[v, u_line].mean() > res.image[v, u_mid].mean() + 40


def test_sky_above_the_horizon_and_ground_below(straight):
    world, r = straight
    res = r.render(world.pose(100.0), 100.0)
    hr = CAM.horizon_row()
    assert (res.labels[: int(hr) - 12] == Label.SKY).all()  # above the distant tree line
    assert (res.labels[int(hr) + 3 :] != Label.SKY).all()
    sky = res.image[: int(hr) - 12].reshape(-1, 3).mean(0)
    assert sky[2] > sky[0]  # a sunny sky is blue


def test_offset_pose_moves_the_lines_as_projected(straight):
    """A car 0.5 m left of the centre sees the lines at d - 0.5 in its own frame."""
    world, r = straight
    res = r.render(world.pose(100.0, offset=0.5), 100.0)
    X, _, _ = CAM.ground_points()
    v = 150
    for d in (-1.75, 1.75):
        u = int(round(expected_column(CAM, X[v, 0], d - 0.5)))
        assert res.labels[v, u] == Label.LANE_MARKING


def test_a_car_ahead_is_drawn_and_labelled_over_the_road():
    world = straight_world()
    world.traffic.append(Thing("car", 120.0, 0.0, (4.4, 1.8, 1.5), (200, 30, 30)))
    r = Renderer(world, CAM, noise=False)
    res = r.render(world.pose(100.0), 100.0)
    # The rear face centre, 20 - 2.2 m ahead at 0.6 m height.
    uv, _ = CAM.project(np.array([[20.0 - 2.2, 0.0, 0.6]]))
    u, v = np.rint(uv[0]).astype(int)
    assert res.labels[v, u] == Label.VEHICLE
    assert res.image[v, u, 0] > res.image[v, u, 1] + 60  # red paint
    # Far beyond the car, on the centre line, the ground is hidden.
    uv_far, _ = CAM.project(np.array([[40.0, 0.0, 0.0]]))
    uf, vf = np.rint(uv_far[0]).astype(int)
    assert res.labels[vf, uf] == Label.VEHICLE


def test_crosswalk_stripes_are_labelled():
    world = straight_world(crosswalks=np.array([110.0]), crosswalk_m=4.0, crosswalk_bar_m=0.5)
    r = Renderer(world, CAM, noise=False)
    res = r.render(world.pose(100.0), 100.0)
    # A bar spans s in [110, 110.5): ground x = 10.25 m ahead, on the centre.
    uv, _ = CAM.project(np.array([[10.25, 0.0, 0.0]]))
    u, v = np.rint(uv[0]).astype(int)
    assert res.labels[v, u] == Label.CROSSWALK
    uv_gap, _ = CAM.project(np.array([[10.75, 0.0, 0.0]]))
    ug, vg = np.rint(uv_gap[0]).astype(int)
    assert res.labels[vg, ug] == Label.ROAD


def test_same_seed_same_frame_other_seed_other_frame():
    a = make_world("mixed-random", 5, 400.0)
    b = make_world("mixed-random", 5, 400.0)
    c = make_world("mixed-random", 6, 400.0)
    fa = Renderer(a, CAM).render(a.pose(60.0), 60.0, 1.0)
    fb = Renderer(b, CAM).render(b.pose(60.0), 60.0, 1.0)
    fc = Renderer(c, CAM).render(c.pose(60.0), 60.0, 1.0)
    assert np.array_equal(fa.image, fb.image) and np.array_equal(fa.labels, fb.labels)
    assert not np.array_equal(fa.image, fc.image)


@pytest.mark.parametrize(
    "name",
    [
        "marked-lanes-cars-crosswalk",
        "no-markings-parked-cars",
        "grass-edge",
        "highway-traffic",
        "construction-roadside",
        "mixed-random",
    ],
)
def test_every_scenario_renders_a_road_below_the_horizon(name):
    world = make_world(name, 1, 400.0)
    res = Renderer(world, CAM).render(world.pose(50.0), 50.0, 0.0)
    assert res.image.shape == (180, 320, 3) and res.image.dtype == np.uint8
    assert res.labels.shape == (180, 320)
    assert set(np.unique(res.labels)) <= set(int(x) for x in Label)
    bottom = res.labels[-20:, 140:180]  # straight ahead, close: the car's own lane
    assert (bottom == Label.ROAD).mean() > 0.5 or (bottom == Label.LANE_MARKING).any()


def test_exact_offset_view_matches_the_flat_ground_warp_of_the_centre_view():
    """The sim and `pilotnet.training.augment` agree on the camera: warping the centre view by the flat-ground
    homography for a 0.5 m shift right and 0.02 rad yaw right gives the rendered view from there."""
    from pilotnet.training.augment import CameraModel, viewpoint_transform

    world = straight_world()
    r = Renderer(world, CAM, noise=False)
    centre = r.render(world.pose(100.0), 100.0).image
    moved = r.render(world.pose(100.0, offset=-0.5, yaw=-0.02), 100.0).image
    model = CameraModel.from_fov(
        CAM.width, CAM.height, CAM.hfov_deg, CAM.mount_height_m, CAM.pitch_rad
    )
    warped = viewpoint_transform(centre, model, 0.5, 0.02)
    rows = slice(int(CAM.horizon_row()) + 25, CAM.height - 4)  # ground, away from the image border
    cols = slice(8, CAM.width - 8)
    err_warp = np.abs(warped[rows, cols].astype(int) - moved[rows, cols].astype(int)).mean()
    err_none = np.abs(centre[rows, cols].astype(int) - moved[rows, cols].astype(int)).mean()
    assert err_warp < 0.35 * err_none
