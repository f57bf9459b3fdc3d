"""NumPy/OpenCV renderer of the road world: flat ground shaded in road coordinates, objects as boxes.

Per camera, the ray of every pixel below the horizon is intersected with the ground once
(`Camera.ground_points`); a ground pixel's point in the car's frame is then the same in every frame.
Per frame the centreline near the car is moved into the car's frame and each ground pixel is
projected onto it (nearest sample on a sparse pixel grid, Newton steps there, bilinear upsampling,
two Newton steps at full resolution), which gives road coordinates (s, d). The ground's colour is a
lookup in the cross-section tables of `crosssection.py` (box filtered per row, so thin far markings
fade instead of flickering), with dashes and crosswalk stripes blended in where they are, then
texture, cast shadows and haze. Vehicles and plants are boxes and ellipses drawn far to near
(painter's algorithm), their shadows first into a ground shadow mask. The label image comes from the
same geometry. Sensor noise is a pre-drawn noise image added at a random offset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from pilotnet.sim.camera import Camera
from pilotnet.sim.crosssection import TEX_SCALE, row_tables
from pilotnet.sim.labels import Label
from pilotnet.sim.world import Pose, Thing, World

MAX_DISTANCE_M = 250.0  # ground beyond this is haze
NEAR_M = 0.25  # near clipping plane (camera depth, m)
_SHIFT = 4  # fillPoly fixed-point bits: sub-pixel polygon edges
_ONE = 1 << _SHIFT
_COARSE = (10, 16)  # rows, columns between the pixels of the coarse projection grid
_NEWTON = 2  # Newton steps at full resolution after the coarse guess
_TEX_CELL_M = 0.025  # ground texture cell
_TEX_N = 1024  # texture size in cells (a power of two: indices wrap with a mask)
_DETAIL_M = 70.0  # beyond this, vehicles lose wheels and lights
_SHADOW_M = 140.0  # beyond this, things cast no shadow


@dataclass
class RenderResult:
    """One rendered frame."""

    image: np.ndarray  # uint8 (H, W, 3) RGB
    labels: np.ndarray | None  # uint8 (H, W) class ids (pilotnet.sim.labels.Label), or None


def _coverage(x, lo, hi, w):
    """Share of a pixel footprint [x - w/2, x + w/2] that lies inside [lo, hi] (box filter)."""
    return np.clip((np.minimum(x + 0.5 * w, hi) - np.maximum(x - 0.5 * w, lo)) / w, 0.0, 1.0)


def _fractal_noise(rng: np.random.Generator, n: int, octaves=((2, 0.3), (8, 0.35), (64, 0.35))):
    """A tileable (n, n) float32 noise of zero mean and unit std: smoothed white noise at a few scales.

    Each octave is white noise on a grid of n / cell points, padded periodically and upsampled with
    cubic interpolation, so the texture wraps without seams.
    """
    out = np.zeros((n, n), np.float32)
    for cell, amp in octaves:
        m = max(2, n // cell)
        base = np.pad(rng.standard_normal((m, m)).astype(np.float32), 2, mode="wrap")
        up = cv2.resize(base, ((m + 4) * cell, (m + 4) * cell), interpolation=cv2.INTER_CUBIC)
        up = up[2 * cell : 2 * cell + n, 2 * cell : 2 * cell + n]
        out += amp * up / max(1e-6, float(up.std()))
    return (out - out.mean()) / float(out.std())


def _box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(B, 3) lower and upper corners of axis-aligned boxes -> (B, 8, 3); corner k: bits x, y, z high."""
    k = np.arange(8)
    sel = np.stack([(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1], -1).astype(bool)  # (8, 3)
    return np.where(sel[None], hi[:, None, :], lo[:, None, :])


# The six faces of a box as corner indices, and their outward normals (object frame).
_FACES = np.array(
    [[0, 2, 6, 4], [1, 5, 7, 3], [0, 4, 5, 1], [2, 3, 7, 6], [0, 1, 3, 2], [4, 6, 7, 5]]
)
_NORMALS = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], float)
_TOP = 5


# A tree's shadow and trunk foot: ten points on the unit circle, (10, 2).
_RING = np.stack(
    [
        np.cos(np.linspace(0, 2 * np.pi, 10, endpoint=False)),
        np.sin(np.linspace(0, 2 * np.pi, 10, endpoint=False)),
    ],
    -1,
)


def _fixed_point(uv: np.ndarray) -> np.ndarray:
    """(N, 2) float pixel coordinates -> (N, 1, 2) int32 in fillPoly's fixed point (clipped)."""
    uv = np.clip(uv, -1e4, 1e4)
    uv *= _ONE
    return np.rint(uv, out=uv).astype(np.int32)[:, None]


def _clip_near(poly: np.ndarray, near: float = NEAR_M) -> np.ndarray:
    """Sutherland-Hodgman clip of a (N, 3) camera-space polygon against the plane z = near."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            out.append(a + (near - a[2]) / (b[2] - a[2]) * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


class Renderer:
    """Renders a World from any pose; holds the per-pixel ground geometry of one camera."""

    def __init__(self, world: World, camera: Camera | None = None, noise: bool = True):
        self.world = world
        self.camera = cam = camera or Camera()
        self.noise = noise
        H, W = cam.height, cam.width
        right, down, fwd = cam._axes()
        self._cam_rot = np.stack([right, down, fwd])  # rows: camera axes in the car frame
        X, Y, _ = cam.ground_points()  # (H, W) each; NaN at and above the horizon
        fwd_x = np.nan_to_num(X[:, 0], nan=np.inf)  # forward distance is the same along a row
        below = np.nonzero(fwd_x <= MAX_DISTANCE_M)[0]
        self.row0 = r0 = int(below[0]) if len(below) else H  # first ground row
        hg = H - r0
        self._gx = X[r0:].astype(np.float32)  # (Hg, W) ground point, metres forward
        self._gy = Y[r0:].astype(np.float32)  # (Hg, W) metres left
        rows_x = X[r0:, 0]
        w_lat = np.abs(rows_x) / cam.fx  # metres per pixel sideways at the image centre
        nxt = np.r_[X[r0 + 1 :, 0], 2 * X[-1, 0] - X[-2, 0]] if hg > 1 else rows_x
        self._w_long = np.maximum(np.abs(rows_x - nxt), 1e-3).astype(np.float32)[:, None]  # (Hg, 1)
        self._w_lat = w_lat.astype(np.float32)[:, None]
        li = world.lighting
        self.visibility = {"sunny": 500.0, "overcast": 260.0, "dusk": 320.0}.get(li.name, 400.0)
        fog = self._fog(rows_x)[:, None].astype(np.float32)  # (Hg, 1)
        self._keep = np.repeat(1 - fog, W, axis=1).astype(np.float32)  # (Hg, W) share not hazed
        self._haze_img = np.ascontiguousarray(
            np.broadcast_to(fog[..., None] * np.asarray(li.haze, np.float32), (hg, W, 3))
        )
        self._tex_fade = np.clip(1.0 - rows_x / 45.0, 0.0, 1.0).astype(np.float32)[:, None]
        # Coarse grid of ground pixels for the initial projection guess, and its upsampling maps.
        cr, cc = _COARSE
        crows = np.unique(np.r_[np.arange(0, hg, cr), hg - 1])
        ccols = np.unique(np.r_[np.arange(0, W, cc), W - 1])
        self._cshape = (len(crows), len(ccols))
        self._cgx = X[r0:][np.ix_(crows, ccols)].ravel()
        self._cgy = Y[r0:][np.ix_(crows, ccols)].ravel()
        ry = np.interp(np.arange(hg), crows, np.arange(len(crows))).astype(np.float32)
        rx = np.interp(np.arange(W), ccols, np.arange(len(ccols))).astype(np.float32)
        self._umap_x, self._umap_y = np.meshgrid(rx, ry)
        self._col_azimuth = np.arctan2(-(np.arange(W) - cam.cx), cam.fx)  # (W,) left positive
        # Per-world constants: colours, cross-section tables, textures, sky, noise.
        self._colors = self._material_colors()
        half_fov = math.radians(cam.hfov_deg) / 2
        self.tables = row_tables(world.style, self._colors, rows_x, w_lat, half_fov)
        self._row_start = self.tables.start.astype(np.int32)[:, None]
        self._row_max = (self.tables.count - 1).astype(np.int32)[:, None]
        self._row_d0 = self.tables.d0[:, None]
        self._row_inv = self.tables.inv_res[:, None]
        rng = np.random.default_rng(world.texture_seed)
        # int8 (std 40) keeps the 1024^2 texture at 1 MB: the per-pixel lookup stays in cache.
        self.texture = (
            np.clip(np.rint(_fractal_noise(rng, _TEX_N) * 40), -127, 127).astype(np.int8).ravel()
        )
        jit = cv2.GaussianBlur(rng.standard_normal((1, _TEX_N >> 2)), (0, 0), 6).ravel()
        self._jitter = (0.1 * jit / jit.std()).astype(np.float32)
        self._treeline = rng.uniform(0, 2 * np.pi, 6), rng.uniform(0.4, 1.0, 6)
        self.sky = self._sky()
        noise_img = rng.normal(0, 2.2, (H + 8, W + 8, 3))
        self._noise_pos = np.clip(noise_img, 0, 255).astype(np.uint8)
        self._noise_neg = np.clip(-noise_img, 0, 255).astype(np.uint8)
        self._frame_rng = np.random.default_rng(world.texture_seed + 1)
        dashed = [m for m in world.style.markings if m.style == "dashed"]
        self._dash = (dashed[0].dash_m, dashed[0].dash_m + dashed[0].gap_m) if dashed else None

    # ----- per-world constants -------------------------------------------------------------------

    def _fog(self, dist):
        vis = self.visibility
        return np.clip(
            (1 - np.exp(-np.asarray(dist) / vis)) / (1 - math.exp(-MAX_DISTANCE_M / vis)), 0, 1
        )

    def _shade(self, rgb) -> np.ndarray:
        li = self.world.lighting
        return np.asarray(rgb, np.float32) * li.exposure * np.asarray(li.tint, np.float32)

    def _material_colors(self) -> dict:
        st = self.world.style
        marks = {m.color: self._shade(m.color) for m in st.markings}
        return {
            "asphalt": self._shade(st.asphalt),
            "terrain": self._shade(st.terrain),
            "curb": self._shade(st.curb_color),
            "gravel": self._shade(st.gravel_color),
            "sidewalk": self._shade(st.sidewalk_color),
            "marking": marks,
            "crosswalk": self._shade((232, 232, 226)),
        }

    def _sky(self) -> np.ndarray:
        """(H, W, 3) uint8: sky gradient from the top colour to the horizon colour, haze below."""
        cam, li = self.camera, self.world.lighting
        hr = cam.horizon_row()
        v = np.arange(cam.height, dtype=np.float32)[:, None]
        w = np.clip(v / max(1.0, hr), 0, 1) ** 0.7
        top, hor = np.asarray(li.sky_top, np.float32), np.asarray(li.sky_horizon, np.float32)
        col = np.where(v > hr, np.asarray(li.haze, np.float32), top * (1 - w) + hor * w)  # (H, 3)
        return np.repeat(col[:, None, :], cam.width, axis=1).clip(0, 255).astype(np.uint8)

    # ----- per frame -------------------------------------------------------------------------------

    def render(self, pose: Pose, s_car: float, t: float = 0.0, labels: bool = True) -> RenderResult:
        """The camera image (and label image) of the car at `pose` at time t; `s_car` is its arc length."""
        cam = self.camera
        H, W, r0 = cam.height, cam.width, self.row0
        img = self.sky.copy()
        lab = None
        if labels:
            lab = np.full((H, W), int(Label.SKY), np.uint8)
            lab[int(math.ceil(cam.horizon_row())) :] = int(Label.OTHER)
        self._draw_sun(img, pose.yaw)
        self._draw_treeline(img, lab, pose.yaw)
        scene = self._scene(pose, s_car, t)
        shadow = np.zeros((H - r0, W), np.uint8)
        self._draw_shadows(shadow, scene)
        if r0 < H:
            ground, glab = self._ground(pose, s_car, shadow, labels)
            img[r0:] = ground
            if lab is not None:
                lab[r0:] = glab
        self._draw_scene(img, lab, scene)
        if self.noise:
            oy, ox = self._frame_rng.integers(0, 8, 2)
            cv2.add(img, self._noise_pos[oy : oy + H, ox : ox + W], dst=img)
            cv2.subtract(img, self._noise_neg[oy : oy + H, ox : ox + W], dst=img)
        return RenderResult(img, lab)

    # ----- ground ---------------------------------------------------------------------------------

    def _road_coords(self, pose: Pose, s_car: float) -> tuple[np.ndarray, np.ndarray]:
        """(s, d) of every ground pixel, float32 (Hg, W) each."""
        cl = self.world.centreline
        i0 = max(0, int((s_car - 30.0) / cl.ds))
        i1 = min(len(cl.x), int((s_car + MAX_DISTANCE_M * 1.6) / cl.ds) + 1)
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        dx, dy = cl.x[i0:i1] - pose.x, cl.y[i0:i1] - pose.y
        wx, wy = c * dx + s * dy, -s * dx + c * dy  # (n,) centre points in the car frame
        h = cl.heading[i0:i1] - pose.yaw
        tc, ts = np.cos(h), np.sin(h)  # (n,) unit tangents
        n = len(wx)
        # Coarse: nearest sample every 4 m for the sparse grid, then Newton steps there.
        cand = np.arange(0, n, max(1, int(round(4.0 / cl.ds))))
        cgx, cgy = self._cgx, self._cgy
        d2 = (cgx[:, None] - wx[cand][None]) ** 2 + (cgy[:, None] - wy[cand][None]) ** 2
        best = cand[np.argmin(d2, axis=1)].astype(np.float64)
        for _ in range(3):
            i = np.clip(np.rint(best), 0, n - 1).astype(np.int64)
            best = i + ((cgx - wx[i]) * tc[i] + (cgy - wy[i]) * ts[i]) / cl.ds
        grid = np.clip(best, 0, n - 1).reshape(self._cshape).astype(np.float32)
        idx = cv2.remap(grid, self._umap_x, self._umap_y, cv2.INTER_LINEAR)  # (Hg, W)
        # The four per-sample values side by side: one gather of 16 bytes a pixel is several
        # times faster than four gathers of 4 (the same numbers either way).
        table = np.stack([wx, wy, tc, ts], -1).astype(np.float32)  # (n, 4)
        gx, gy = self._gx, self._gy
        inv = np.float32(1.0 / cl.ds)
        for it in range(_NEWTON):
            f = idx + np.float32(0.5)
            i = np.clip(f, 0, n - 1, out=f).astype(np.int32)
            at = table.take(i, axis=0)  # (Hg, W, 4)
            ex = gx - at[..., 0]
            ey = gy - at[..., 1]
            cs, sn = at[..., 2], at[..., 3]
            along = ex * cs + ey * sn
            if it < _NEWTON - 1:
                idx = i + along * inv
        d = ey * cs - ex * sn
        s = (i + i0).astype(np.float32) * np.float32(cl.ds) + along
        return s, d

    def _ground(self, pose: Pose, s_car: float, shadow: np.ndarray, labels: bool):
        """Shaded ground rows (Hg, W, 3) uint8 and their labels (Hg, W) uint8 (or None)."""
        w, st, tb = self.world, self.world.style, self.tables
        s, d = self._road_coords(pose, s_car)
        iu = (s * np.float32(1 / _TEX_CELL_M)).astype(np.int32) & (_TEX_N - 1)
        if st.edge == "grass":
            # A ragged asphalt edge: shift d near the edges by a smooth function of s.
            mid = 0.5 * (st.right_edge + st.left_edge)
            half = 0.5 * (st.left_edge - st.right_edge)
            off = d - mid
            near_edge = np.abs(off) > half - 0.8
            d = np.where(near_edge, d + np.sign(off) * self._jitter[iu >> 2], d)
        k = (d - self._row_d0) * self._row_inv
        k = (
            np.clip(k + 0.5, 0, self._row_max).astype(np.int32) + self._row_start
        )  # (Hg, W) table index
        rgba = tb.rgba.take(k)
        lab = tb.label.take(k) if labels else None
        if self._dash is not None:
            near = np.nonzero(tb.near_dash.take(k))
            if len(near[0]):
                dash_len, period = self._dash
                cov = _coverage(
                    np.mod(s[near], period),
                    0.0,
                    dash_len,
                    np.minimum(self._w_long[near[0], 0], period),
                )
                kk = k[near]
                a = rgba[near].view(np.uint8).reshape(-1, 4).astype(np.float32)
                b = tb.rgba_dash.take(kk).view(np.uint8).reshape(-1, 4).astype(np.float32)
                mix = a + cov[:, None] * (b - a)
                rgba[near] = np.rint(mix).astype(np.uint8).view(np.uint32).ravel()
                if lab is not None:
                    lab[near] = np.where(cov > 0.5, tb.label_dash.take(kk), lab[near])
        self._paint_crosswalks(rgba, lab, s, d, s_car)
        px = rgba.view(np.uint8).reshape(s.shape + (4,))
        # Brightness: texture (strength from the table's A byte, fading with distance), shadows, haze.
        iv = (d * np.float32(1 / _TEX_CELL_M)).astype(np.int32) & (_TEX_N - 1)
        tex = self.texture.take(iu * _TEX_N + iv)
        gain = px[..., 3] * (self._tex_fade * np.float32(TEX_SCALE / 40)) + np.float32(
            0.04 * st.wear / 40
        )
        bright = self._keep * (1.0 + gain * tex)
        li = w.lighting
        if li.shadow > 0:
            bright *= 1.0 - shadow * np.float32(li.shadow / 255.0)
        rgb = cv2.cvtColor(px, cv2.COLOR_RGBA2RGB).astype(np.float32)
        out = cv2.multiply(rgb, cv2.merge([bright, bright, bright]))
        out = cv2.add(out, self._haze_img)
        return cv2.convertScaleAbs(out), lab

    def _paint_crosswalks(self, rgba, lab, s, d, s_car: float) -> None:
        w, st = self.world, self.world.style
        cw = w.crosswalks[(w.crosswalks > s_car - 10) & (w.crosswalks < s_car + MAX_DISTANCE_M)]
        color = self._colors["crosswalk"]
        bar = w.crosswalk_bar_m
        for cs in cw:
            rows = np.nonzero(((s >= cs) & (s < cs + w.crosswalk_m)).any(axis=1))[0]
            if not len(rows):
                continue
            sl = slice(rows[0], rows[-1] + 1)
            ss, dd = s[sl], d[sl]
            wl, wg = self._w_lat[sl], np.minimum(self._w_long[sl], 2 * bar)
            cov = _coverage(ss, cs, cs + w.crosswalk_m, wg) * _coverage(
                np.mod(ss - cs, 2 * bar), 0.0, bar, wg
            )
            cov *= _coverage(dd, st.right_edge + 0.3, st.left_edge - 0.3, wl)
            hit = np.nonzero(cov > 0.01)
            if not len(hit[0]):
                continue
            block = rgba[sl]
            a = block[hit].view(np.uint8).reshape(-1, 4).astype(np.float32)
            c = cov[hit][:, None]
            a[:, :3] += c * (color - a[:, :3])
            a[:, 3] *= 1 - c[:, 0]
            block[hit] = np.rint(a).astype(np.uint8).view(np.uint32).ravel()
            if lab is not None:
                lab[sl][hit] = np.where(cov[hit] > 0.5, int(Label.CROSSWALK), lab[sl][hit])

    def _draw_sun(self, img: np.ndarray, yaw: float) -> None:
        """The sun's disc and glow where it stands in view (low suns at dusk); labelled sky."""
        cam, li = self.camera, self.world.lighting
        if li.name == "overcast":
            return
        rel = (li.sun_azimuth - yaw + math.pi) % (2 * math.pi) - math.pi  # left of the heading
        if abs(rel) > math.radians(cam.hfov_deg) / 2 + 0.2:
            return
        u = cam.cx - cam.fx * math.tan(rel)
        v = cam.horizon_row() - cam.fy * math.tan(li.sun_elevation) / math.cos(rel)
        if v < -40 or v > self.row0:
            return
        r = cam.fx * math.radians(0.6)
        patch = self.__dict__.get("_sun_patch")
        if patch is None:
            # The glow, blurred once per renderer on a patch around the sun (not per frame).
            half = int(15 * r) + 1
            patch = np.zeros((2 * half, 2 * half, 3), np.uint8)
            c = (half * _ONE, half * _ONE)
            cv2.circle(patch, c, int(6 * r * _ONE), (60, 50, 30), -1, cv2.LINE_AA, _SHIFT)
            cv2.circle(patch, c, int(3 * r * _ONE), (70, 60, 40), -1, cv2.LINE_AA, _SHIFT)
            patch = self._sun_patch = cv2.GaussianBlur(patch, (0, 0), 3 * r)
        half = patch.shape[0] // 2
        x0, y0 = int(round(u)) - half, int(round(v)) - half
        H, W = img.shape[:2]
        ix0, iy0, ix1, iy1 = max(0, x0), max(0, y0), min(W, x0 + 2 * half), min(H, y0 + 2 * half)
        if ix1 > ix0 and iy1 > iy0:
            view = img[iy0:iy1, ix0:ix1]
            cv2.add(view, patch[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0], dst=view)
        centre = (int(round(u * _ONE)), int(round(v * _ONE)))
        cv2.circle(img, centre, int(r * _ONE), (255, 250, 225), -1, cv2.LINE_AA, _SHIFT)

    def _draw_treeline(self, img: np.ndarray, lab: np.ndarray | None, yaw: float) -> None:
        """A distant tree line on the horizon that turns with the car (1 to 2.5 degrees high)."""
        cam = self.camera
        phases, amps = self._treeline
        az = yaw + self._col_azimuth  # (W,)
        k = np.arange(1, 7)[:, None]
        wave = (amps[:, None] * np.sin(k * 3 * az[None] + phases[:, None])).sum(0) / 3
        height = cam.fy * np.tan(np.clip(0.028 + 0.012 * wave, 0.004, 0.05))  # (W,) pixels
        hr = cam.horizon_row()
        top = int(max(0, math.floor(hr - height.max())))
        bot = int(min(self.row0, math.ceil(hr) + 1))
        if bot <= top:
            return
        rows = np.arange(top, bot, dtype=np.float32)[:, None]  # (h, 1)
        mask = rows >= (hr - height)[None]  # (h, W)
        li = self.world.lighting
        color = np.asarray(li.treeline, np.float32) * 0.55 + np.asarray(li.haze, np.float32) * 0.45
        img[top:bot][mask] = color.astype(np.uint8)
        if lab is not None:
            lab[top:bot][mask] = int(Label.VEGETATION)

    # ----- objects ---------------------------------------------------------------------------------

    def _scene(self, pose: Pose, s_car: float, t: float) -> dict | None:
        """The things in view with their boxes in camera coordinates, farthest first (vectorised)."""
        view = self._things_in_view(pose, s_car, t)
        if view is None:
            return None
        things, order, vx, vy, yaws, dist = view
        items = []
        lo: list[tuple] = []
        hi: list[tuple] = []
        col: list[tuple] = []
        roof: list[tuple] = []
        rear_only: list[bool] = []
        for i in order:
            th = things[i]
            boxes = _thing_boxes(th, detail=dist[i] < _DETAIL_M)
            b0 = len(lo)
            for b in boxes:
                lo.append(b[0])
                hi.append(b[1])
                col.append(b[2])
                roof.append(b[3] if len(b) > 3 else b[2])
                rear_only.append(len(b) > 4 and b[4] == "rear")
            items.append(
                (th, float(vx[i]), float(vy[i]), float(yaws[i]), float(dist[i]), b0, len(lo))
            )
        sun = self._sun_in_car(pose)
        scene: dict = {"items": items, "sun": sun}
        if lo:
            scene.update(self._project_boxes(items, lo, hi, col, roof, rear_only, sun))
        return scene

    def _things_in_view(self, pose: Pose, s_car: float, t: float) -> tuple | None:
        """(things, the indices of those in view farthest first, their car-frame x, y, yaw and
        distance), or None when nothing is in view."""
        w, cam = self.world, self.camera
        things = w.things_between(s_car - 15.0, s_car + MAX_DISTANCE_M * 1.3, t)
        if not things:
            return None
        st = np.array([th.s_at(t) for th in things])
        dd = np.array([th.d for th in things])
        x, y, h = w.centreline.to_world(np.clip(st, 0, w.length), dd)
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        vx = c * (x - pose.x) + s * (y - pose.y)
        vy = -s * (x - pose.x) + c * (y - pose.y)
        dist = np.hypot(vx, vy)
        radius = np.array([max(th.size[0], th.size[1]) for th in things])
        half = math.radians(cam.hfov_deg) / 2
        ang = np.abs(np.arctan2(vy, vx))
        keep = (
            (st >= 0) & (st <= w.length) & (dist < MAX_DISTANCE_M) & (vx > -radius - 1.0)
            & ((ang < half + 0.05) | (ang < half + np.arctan2(radius, np.maximum(dist - radius, 0.1))))
        )  # fmt: skip
        order = [i for i in np.argsort(-dist) if keep[i]]
        if not order:
            return None
        yaws = (
            h - pose.yaw + np.array([th.yaw + (math.pi if th.speed < 0 else 0.0) for th in things])
        )
        return things, order, vx, vy, yaws, dist

    def _project_boxes(
        self,
        items: list[tuple],
        lo: list[tuple],
        hi: list[tuple],
        col: list[tuple],
        roof: list[tuple],
        rear_only: list[bool],
        sun: np.ndarray,
    ) -> dict[str, np.ndarray]:
        """The boxes' corners in the camera (pc, uv, z) and their faces' visibility and colour."""
        cam, li = self.camera, self.world.lighting
        nb = len(lo)
        owner = np.zeros(nb, np.int64)
        for j, it in enumerate(items):
            owner[it[5] : it[6]] = j
        bx = np.array([it[1] for it in items])[owner]
        by = np.array([it[2] for it in items])[owner]
        byaw = np.array([it[3] for it in items])[owner]
        bdist = np.array([it[4] for it in items])[owner]
        corners = _box_corners(np.array(lo), np.array(hi))  # (B, 8, 3) object frame
        cb, sb = np.cos(byaw)[:, None], np.sin(byaw)[:, None]
        car = np.empty_like(corners)
        car[..., 0] = cb * corners[..., 0] - sb * corners[..., 1] + bx[:, None]
        car[..., 1] = sb * corners[..., 0] + cb * corners[..., 1] + by[:, None]
        car[..., 2] = corners[..., 2]
        pc = (car - [0.0, 0.0, cam.mount_height_m]) @ self._cam_rot.T  # (B, 8, 3) camera frame
        z = pc[..., 2]
        zs = np.where(z > NEAR_M, z, 1.0)
        uv = np.stack([cam.cx + cam.fx * pc[..., 0] / zs, cam.cy + cam.fy * pc[..., 1] / zs], -1)
        # Faces: visibility, light, colour (fogged).
        nrm = np.empty((nb, 6, 3))
        nrm[..., 0] = cb * _NORMALS[:, 0] - sb * _NORMALS[:, 1]
        nrm[..., 1] = sb * _NORMALS[:, 0] + cb * _NORMALS[:, 1]
        nrm[..., 2] = _NORMALS[:, 2]
        centre = car[:, _FACES].mean(2)  # (B, 6, 3)
        to_face = centre - [0.0, 0.0, cam.mount_height_m]
        visible = (nrm * to_face).sum(-1) < 0  # (B, 6)
        # Lights on a vehicle's back show only their rear face (the others lie inside the body).
        visible[np.array(rear_only), 1:] = False
        light = 0.62 + 0.38 * np.clip(nrm @ sun, 0, 1) * min(1.0, li.shadow / 0.45)
        light[:, _TOP] += 0.1
        base = np.where(
            np.arange(6)[None, :, None] == _TOP, np.array(roof)[:, None], np.array(col)[:, None]
        )
        rgb = self._shade(base) * light[..., None]
        fog = self._fog(bdist)[:, None, None]
        rgb = rgb * (1 - fog) + fog * np.asarray(li.haze, np.float32)
        zf = z[:, _FACES]  # (B, 6, 4)
        return dict(
            pc=pc, uv=uv, z=z, visible=visible, rgb=np.clip(rgb, 0, 255),
            face_front=(zf > NEAR_M).all(-1), face_any=(zf > NEAR_M).any(-1),
        )  # fmt: skip

    def _sun_in_car(self, pose: Pose) -> np.ndarray:
        li = self.world.lighting
        a = li.sun_azimuth - pose.yaw
        ce = math.cos(li.sun_elevation)
        return np.array([math.cos(a) * ce, math.sin(a) * ce, math.sin(li.sun_elevation)])

    def _ground_polys(self, hulls: list[np.ndarray]) -> list[np.ndarray | None]:
        """(N, 2) convex ground polygons in the car frame -> fixed-point pixel polygons (row0 at 0);
        None for one wholly behind the near plane."""
        # All of a frame's shadow polygons in one projection: polygon by polygon, numpy's cost per
        # call was more than the arithmetic. Each row's numbers are the same either way.
        cam = self.camera
        sizes = [len(h) for h in hulls]
        ends = np.cumsum(sizes).tolist()
        pts = np.empty((ends[-1] if ends else 0, 3))
        pts[:, :2] = np.concatenate(hulls) if hulls else np.zeros((0, 2))
        pts[:, 2] = -cam.mount_height_m
        pc = pts @ self._cam_rot.T  # (N, 3) camera frame
        behind = pc[:, 2] < NEAR_M
        z = np.where(behind, 1.0, pc[:, 2])  # rows behind are clipped below, never divided here
        fixed = _fixed_point(self._pixels(pc, z, self.row0))  # (N, 1, 2)
        out: list[np.ndarray | None] = []
        for a, b in zip([0, *ends[:-1]], ends, strict=True):
            if not behind[a:b].any():
                out.append(fixed[a:b])
                continue
            clipped = _clip_near(pc[a:b])
            if len(clipped) < 3:
                out.append(None)
                continue
            out.append(_fixed_point(self._pixels(clipped, clipped[:, 2], self.row0)))
        return out

    def _pixels(self, pc: np.ndarray, z: np.ndarray, row0: float = 0.0) -> np.ndarray:
        """(N, 3) camera-frame points over depths z (N,) -> (N, 2) pixel coordinates, rows from row0."""
        cam = self.camera
        uv = np.empty((len(pc), 2))
        uv[:, 0] = cam.cx + cam.fx * pc[:, 0] / z
        uv[:, 1] = cam.cy + cam.fy * pc[:, 1] / z - row0
        return uv

    def _draw_shadows(self, mask: np.ndarray, scene: dict | None) -> None:
        if scene is None:
            return
        li = self.world.lighting
        sun = scene["sun"]
        # Ground displacement per metre of height; capped (sun >= 17 deg) so low suns do not lay
        # 60 m shadows across the whole view.
        along = sun[:2] / max(sun[2], 0.3)
        cast = int(255 * min(1.0, li.shadow / 0.5))
        contact = max(cast, 150)
        polys: list[tuple[np.ndarray, int]] = []
        for th, x, y, yaw, dist, _, _ in scene["items"]:
            if dist > _SHADOW_M:
                continue
            if th.kind in ("tree", "bush"):
                r, hgt = th.size[0], th.size[2]
                zc = hgt - 0.85 * r if th.kind == "tree" else 0.5 * hgt
                pts = np.concatenate([_RING * r + [x, y] - zc * along, _RING * 0.3 + [x, y]])
                polys.append((pts, cast))
            else:
                L, Wd, Hh = th.size
                c, s = math.cos(yaw), math.sin(yaw)
                foot = np.array(
                    [[-L / 2, -Wd / 2], [L / 2, -Wd / 2], [L / 2, Wd / 2], [-L / 2, Wd / 2]]
                )
                foot = foot @ np.array([[c, s], [-s, c]]) + [x, y]
                polys += [(np.concatenate([foot, foot - 0.85 * Hh * along]), cast), (foot, contact)]
        polys = [(pts, value) for pts, value in polys if value > 0]
        hulls = [cv2.convexHull(p.astype(np.float32))[:, 0, :].astype(np.float64) for p, _ in polys]
        for poly, (_, value) in zip(self._ground_polys(hulls), polys, strict=True):
            if poly is not None:
                cv2.fillPoly(mask, [poly], value, cv2.LINE_AA, _SHIFT)

    def _draw_scene(self, img: np.ndarray, lab: np.ndarray | None, scene: dict | None) -> None:
        if scene is None:
            return
        cam = self.camera
        H, W = cam.height, cam.width
        if "uv" in scene:  # else nothing but bushes: canopies, no boxes
            uv, z, face_front = scene["uv"], scene["z"], scene["face_front"]  # (B, 8, 2), (B, 8)
            # The per-box tests and fixed-point corners for all the frame's boxes at once: box by
            # box, numpy's cost per call was most of a busy frame's drawing time.
            front = z > NEAR_M  # (B, 8)
            all_front = front.all(1)
            lo_uv, hi_uv = uv.min(1), uv.max(1)  # (B, 2)
            outside = (hi_uv[:, 0] < 0) | (lo_uv[:, 0] > W) | (hi_uv[:, 1] < 0) | (lo_uv[:, 1] > H)
            tiny = (hi_uv - lo_uv).max(1) < 0.4
            skip = (~front.any(1) | (all_front & (outside | tiny))).tolist()
            fixed = np.round(uv * _ONE).astype(np.int32)  # (B, 8, 2)
            faces = [np.nonzero(row)[0].tolist() for row in scene["visible"] & scene["face_any"]]
            rgb = scene["rgb"].tolist()  # (B, 6, 3) as lists: cv2 takes a colour as a sequence
        for th, x, y, _yaw, dist, b0, b1 in scene["items"]:
            label = int(Label.VEGETATION if th.kind in ("tree", "bush") else Label.VEHICLE)
            # Within a thing, far boxes first (a construction vehicle's counterweight, its bucket).
            depth = z[b0:b1].mean(1) if b1 > b0 else ()
            for b in (b0 + np.argsort(-np.asarray(depth), kind="stable")).tolist():
                if skip[b]:
                    continue
                box_front = bool(all_front[b])
                for f in faces[b]:
                    if face_front[b, f]:
                        poly = fixed[b, _FACES[f]][:, None]
                    else:
                        pc = _clip_near(scene["pc"][b, _FACES[f]])
                        if len(pc) < 3:
                            continue
                        poly = _fixed_point(self._pixels(pc, pc[:, 2]))
                    cv2.fillPoly(img, [poly], rgb[b][f], cv2.LINE_AA, _SHIFT)
                    if lab is not None and not box_front:
                        cv2.fillPoly(lab, [poly], label, cv2.LINE_8, _SHIFT)
                if lab is not None and box_front:
                    hull = cv2.convexHull(fixed[b])
                    cv2.fillPoly(lab, [hull], label, cv2.LINE_8, _SHIFT)
            if th.kind in ("tree", "bush"):
                self._draw_canopy(img, lab, th, x, y, dist, scene["sun"])

    def _draw_canopy(self, img, lab, th: Thing, x, y, dist, sun) -> None:
        cam = self.camera
        r, hgt = th.size[0], th.size[2]
        zc, ry = (hgt - r * 0.85, r * 0.9) if th.kind == "tree" else (hgt * 0.5, hgt * 0.5)
        (ru, rd, rf) = self._cam_rot  # camera axes in the car frame, as rows
        z = zc - cam.mount_height_m
        cx_, cy_, cz_ = (float(a[0] * x + a[1] * y + a[2] * z) for a in (ru, rd, rf))
        if cz_ < NEAR_M + r:
            return
        u, v = cam.cx + cam.fx * cx_ / cz_, cam.cy + cam.fy * cy_ / cz_
        ax, ay = cam.fx * r / cz_, cam.fy * ry / cz_
        if ax < 0.3 or u + ax < 0 or u - ax > cam.width or v + ay < 0:
            return
        li = self.world.lighting
        base = th.__dict__.get("_shaded")
        if base is None:
            base = th.__dict__["_shaded"] = self._shade(th.color).tolist()
        vis = self.visibility
        fog = min(1.0, (1 - math.exp(-dist / vis)) / (1 - math.exp(-MAX_DISTANCE_M / vis)))

        def tone(k):
            return [
                min(255.0, c * k * (1 - fog) + h * fog) for c, h in zip(base, li.haze, strict=True)
            ]

        centre = (int(round(u * _ONE)), int(round(v * _ONE)))
        axes = (int(round(ax * _ONE)), int(round(ay * _ONE)))
        cv2.ellipse(img, centre, axes, 0, 0, 360, tone(0.72), -1, cv2.LINE_AA, _SHIFT)
        if ax > 2.5:
            # A lit side toward the sun: sun on the camera's right (negative y) lights the right.
            side = 1 if sun[1] < 0 else -1
            c2 = (centre[0] + side * axes[0] // 6, centre[1] - axes[1] // 6)
            cv2.ellipse(
                img,
                c2,
                (axes[0] * 3 // 4, axes[1] * 3 // 4),
                0,
                0,
                360,
                tone(1.0),
                -1,
                cv2.LINE_AA,
                _SHIFT,
            )
            c3 = (centre[0] + side * axes[0] // 3, centre[1] - axes[1] // 3)
            cv2.ellipse(
                img,
                c3,
                (axes[0] * 2 // 5, axes[1] * 2 // 5),
                0,
                0,
                360,
                tone(1.2),
                -1,
                cv2.LINE_AA,
                _SHIFT,
            )
        if lab is not None:
            cv2.ellipse(lab, centre, axes, 0, 0, 360, int(Label.VEGETATION), -1, cv2.LINE_8, _SHIFT)


def _thing_boxes(th: Thing, detail: bool) -> list[tuple]:
    """The boxes (lo, hi, colour[, roof colour]) of a thing in its own frame, cached per thing."""
    key = "_boxes_detail" if detail else "_boxes"
    cached = th.__dict__.get(key)
    if cached is None:
        cached = vehicle_boxes(th, detail) if th.kind not in ("tree", "bush") else plant_boxes(th)
        th.__dict__[key] = cached
    return cached


def plant_boxes(th: Thing) -> list[tuple]:
    """A tree's trunk (a bush has none; its canopy is drawn as an ellipse)."""
    if th.kind != "tree":
        return []
    r, hgt = th.size[0], th.size[2]
    tw = 0.12 + 0.05 * r
    return [((-tw, -tw, 0.0), (tw, tw, hgt - 1.2 * r), (88, 66, 46))]


def vehicle_boxes(th: Thing, detail: bool = True) -> list[tuple]:
    """The boxes (lo, hi, colour[, roof colour]) of a vehicle in its frame (x forward, y left, z up).

    Boxes are listed back to front in drawing order: wheels, body, cabin, then lights.
    """
    L, W, H = th.size
    tyre, glass, red = (28, 28, 30), (48, 56, 66), (190, 20, 20)
    col = th.color
    boxes: list[tuple] = []
    if th.kind == "construction":
        wr = 0.65
        if detail:
            boxes += [
                ((sx - wr, sy - 0.3, 0.0), (sx + wr, sy + 0.3, 2 * wr), tyre)
                for sx in (-L / 2 + 0.9, L / 2 - 0.9)
                for sy in (-W / 2 + 0.3, W / 2 - 0.3)
            ]
        boxes += [((-L / 2, -W / 2, 0.7), (L / 2, W / 2, 1.7), col)]
        cab = tuple(
            int(0.45 * c + 0.55 * g) for c, g in zip(col, glass, strict=True)
        )  # glass in a frame
        boxes += [((-L / 2 + 0.1, -W / 2 + 0.2, 1.7), (-L / 2 + 1.9, W / 2 - 0.2, H), cab, col)]
        boxes += [
            ((-L / 2 - 0.3, -W / 2 + 0.1, 0.9), (-L / 2, W / 2 - 0.1, 1.6), (60, 58, 52))
        ]  # weight
        boxes += [((L / 2 - 1.8, -0.25, 1.7), (L / 2 + 0.4, 0.25, 2.4), col)]  # boom
        boxes += [((L / 2 + 0.2, -0.8, 0.15), (L / 2 + 1.2, 0.8, 1.0), (70, 66, 58))]  # bucket
        return boxes
    if detail:
        wheel_x = L / 2 - 0.8
        boxes += [
            ((sx - 0.33, sy - 0.11, 0.0), (sx + 0.33, sy + 0.11, 0.64), tyre)
            for sx in (-wheel_x, wheel_x)
            for sy in (-W / 2 + 0.1, W / 2 - 0.1)
        ]
    if th.kind == "van":
        boxes += [((-L / 2, -W / 2, 0.32), (L / 2, W / 2, H * 0.55), col)]
        boxes += [((-L / 2, -W / 2 + 0.02, H * 0.55), (L / 2 - 0.9, W / 2 - 0.02, H), col)]
        boxes += [
            (
                (L / 2 - 0.9, -W / 2 + 0.05, H * 0.55),
                (L / 2 - 0.3, W / 2 - 0.05, H * 0.92),
                glass,
                col,
            )
        ]
    else:
        boxes += [((-L / 2, -W / 2, 0.3), (L / 2, W / 2, 0.95), col)]
        boxes += [
            ((-L / 2 + 0.75, -W / 2 + 0.12, 0.95), (L / 2 - 1.3, W / 2 - 0.12, H), glass, col)
        ]
    if detail:
        # Rear lights: 2 cm proud of the back, drawn only where the back faces the camera.
        boxes += [
            ((-L / 2 - 0.02, sy, 0.7), (-L / 2, sy + 0.3, 0.86), red, red, "rear")
            for sy in (-W / 2 + 0.05, W / 2 - 0.35)
        ]
    return boxes
