"""The 3D view: the road from above, the camera frustum, both paths, and where the network looks.

The camera frame with its saliency overlay is warped onto the ground plane through the camera
calibration (a bird's-eye view under the flat-ground assumption), so the salient regions appear
where they lie on the road. World frame = vehicle frame: x forward, y left, z up, metres.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np
import viser
import viser.transforms as vtf

from app import draw
from app.geometry import GroundCamera, arc_points

# The patch of road shown from above: metres ahead and to each side, and its resolution.
AHEAD_M = (3.0, 43.0)
SIDE_M = 12.0
PX_PER_M = 8
# Where a tab's 3D view starts: behind and above the car, looking down the road.
CAMERA_POSITION = (-12.0, 0.0, 30.0)
CAMERA_LOOK_AT = (20.0, 0.0, 0.0)
# The note's lines are short and centred above the far end of the road: the view between the
# monitor and the controls can be narrow (about 120 px at 1280x800).
NOTE_MAX_CHARS = 18


def camera_note(assumed: bool) -> str:
    """The 3D view's note on where the camera model comes from, in lines of NOTE_MAX_CHARS."""
    if assumed:
        return "camera assumed:\n60 deg FOV,\n1.5 m high, level\n(none in the log)"
    return "camera from the\nlog's calibration"


@lru_cache(maxsize=8)
def _bev_maps(camera: GroundCamera) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps from bird's-eye pixels to camera pixels (rows: far to near, cols: left to right)."""
    rows = int((AHEAD_M[1] - AHEAD_M[0]) * PX_PER_M)
    cols = int(2 * SIDE_M * PX_PER_M)
    r, c = np.mgrid[0:rows, 0:cols].astype(np.float64)
    x = AHEAD_M[1] - (r + 0.5) / PX_PER_M  # top row is the far end
    y = SIDE_M - (c + 0.5) / PX_PER_M  # left column is +y (left of the car)
    uv = camera.project(np.stack([x.ravel(), y.ravel()], axis=1)).reshape(rows, cols, 2)
    uv = np.nan_to_num(uv, nan=-1.0)
    return uv[..., 0].astype(np.float32), uv[..., 1].astype(np.float32)


def birds_eye(image: np.ndarray, camera: GroundCamera) -> np.ndarray:
    """(H, W, 3) camera image or (H, W) mask -> the same seen from above, (rows, cols[, 3])."""
    mx, my = _bev_maps(camera)
    border = (40, 40, 44) if image.ndim == 3 else 0  # dark grey road beyond the view, mask 0
    return cv2.remap(
        image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=border
    )


def _box_edges(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> np.ndarray:
    """(12, 2, 3) end points of the edges of an axis-aligned box."""
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]
    return np.stack([corners[[i, j]] for i, j in edges])


def _quat(matrix: np.ndarray) -> np.ndarray:
    return vtf.SO3.from_matrix(matrix).wxyz


def camera_orientation(camera: GroundCamera) -> np.ndarray:
    """wxyz of the camera in the vehicle frame (viser frustums: +z forward, +x right, +y down)."""
    c, s = math.cos(camera.pitch_rad), math.sin(camera.pitch_rad)
    right = [0.0, -1.0, 0.0]
    down = [-s, 0.0, -c]
    forward = [c, 0.0, -s]
    return _quat(np.array([right, down, forward]).T)


class RoadScene:
    """One tab's 3D scene; `update` replaces the ground image and the paths."""

    def __init__(self, client: viser.ClientHandle):
        self.client = client
        sc = client.scene
        sc.set_up_direction("+z")
        # Nothing here is lit (lines, a label, unlit images): viser's default lights, their shadow
        # maps and the environment map only add to each redraw (software WebGL, once a second per
        # tab, without a GPU) for the same pixels on screen.
        sc.configure_default_lights(enabled=False, cast_shadow=False)
        sc.configure_environment_map(hdri=None)
        sc.add_grid(
            "/grid",
            width=2 * SIDE_M,
            height=AHEAD_M[1],
            position=(AHEAD_M[1] / 2, 0, -0.02),
            cell_size=1.0,
            section_size=5.0,
            plane="xy",
        )
        # The car as a wireframe outline: a lit mesh makes the client redraw continuously, which
        # costs a core of software rendering in a browser without a GPU.
        sc.add_line_segments(
            "/car",
            _box_edges((-3.85, -0.9, 0.0), (0.65, 0.9, 1.4)),
            colors=(60, 60, 70),
            thickness=0.06,
        )
        self._frustum: viser.CameraFrustumHandle | None = None
        self._camera: GroundCamera | None = None
        client.camera.position = CAMERA_POSITION
        client.camera.look_at = CAMERA_LOOK_AT
        client.camera.up_direction = (0.0, 0.0, 1.0)

    def update(
        self,
        camera: GroundCamera,
        frame: np.ndarray,
        mask_frame: np.ndarray,
        predicted: float,
        driver: float | None,
    ) -> None:
        """Ground image from the camera frame with its saliency overlay, the frustum and the paths."""
        sc = self.client.scene
        # Warp frame and mask separately and overlay at the (small) ground image's size.
        bev = draw.overlay_mask(birds_eye(frame, camera), birds_eye(mask_frame, camera))
        rows, cols = bev.shape[:2]
        length, width = rows / PX_PER_M, cols / PX_PER_M
        # Image plane: local +x (image right) = world -y, local +y (image up) = world +x.
        wxyz = _quat(np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
        with self.client.atomic():
            sc.add_image(
                "/ground/saliency",
                bev,
                render_width=width,
                render_height=length,
                format="jpeg",
                jpeg_quality=80,
                cast_shadow=False,
                receive_shadow=False,
                wxyz=wxyz,
                position=(AHEAD_M[0] + length / 2, 0.0, 0.0),
            )
            if camera != self._camera:
                sc.add_label(
                    "/note",
                    camera_note(camera.assumed),
                    position=(AHEAD_M[1] + 2.0, 0.0, 0.0),
                    anchor="bottom-center",
                    font_screen_scale=0.85,
                )
                vfov = 2 * math.atan(camera.height / 2 / camera.fy)
                self._frustum = sc.add_camera_frustum(
                    "/camera",
                    fov=vfov,
                    aspect=camera.width / camera.height,
                    scale=1.2,
                    color=draw.ROI_GREEN,
                    wxyz=camera_orientation(camera),
                    position=(0.0, 0.0, camera.height_m),
                )
                self._camera = camera
            self._path("/path/predicted", predicted, draw.PREDICTED)
            if driver is not None:
                self._path("/path/driver", driver, draw.DRIVER)
            else:
                try:
                    sc.remove_by_name("/path/driver")
                except Exception:
                    pass

    def _path(self, name: str, curvature: float, color) -> None:
        pts = arc_points(curvature, length_m=AHEAD_M[1], n=40, start_m=0.0)
        xyz = np.concatenate([pts, np.full((len(pts), 1), 0.05)], axis=1)
        self.client.scene.add_spline_catmull_rom(name, xyz, color=color, thickness=0.25)
