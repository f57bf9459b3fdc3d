"""Road geometry: a centreline of smoothly changing curvature and the road frame (s along, d left).

The centreline is the centre of the lane the car drives in. It is built from a curvature profile
kappa(s) (1/m, positive = turning left) sampled every `ds` metres and integrated exactly as a chain of
circular arcs, so heading and position are consistent with the curvature to rounding error.
Points of the ground are mapped to road coordinates (s, d) by projecting onto the nearest centreline
point: a coarse search over samples, then Newton steps along the tangent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Centreline:
    """Samples of the lane centre every `ds` metres from s = 0: position, heading, curvature."""

    ds: float
    x: np.ndarray  # (n,) metres, world frame
    y: np.ndarray  # (n,)
    heading: np.ndarray  # (n,) radians, counter-clockwise from world X
    curvature: np.ndarray  # (n,) 1/m, positive = left

    @classmethod
    def from_curvature(cls, curvature: np.ndarray, ds: float, x0=0.0, y0=0.0, heading0=0.0):
        """Integrate a curvature profile (one value per sample) into positions and headings."""
        k = np.asarray(curvature, np.float64)
        dpsi = k[:-1] * ds  # heading change over each step (arc of constant curvature)
        heading = heading0 + np.concatenate([[0.0], np.cumsum(dpsi)])
        # Exact chord of a circular arc: length ds * sinc(dpsi / 2) along the mean heading.
        chord = ds * np.sinc(dpsi / (2 * np.pi))
        mid = heading[:-1] + dpsi / 2
        x = x0 + np.concatenate([[0.0], np.cumsum(chord * np.cos(mid))])
        y = y0 + np.concatenate([[0.0], np.cumsum(chord * np.sin(mid))])
        return cls(ds, x, y, heading, k)

    @property
    def length(self) -> float:
        return (len(self.x) - 1) * self.ds

    def _index(self, s) -> tuple[np.ndarray, np.ndarray]:
        f = np.clip(np.asarray(s, np.float64) / self.ds, 0, len(self.x) - 1.000001)
        i = np.floor(f).astype(np.int64)
        return i, f - i

    def sample(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, heading) of the centreline at arc length(s) s, linearly interpolated."""
        i, w = self._index(s)
        x = self.x[i] * (1 - w) + self.x[i + 1] * w
        y = self.y[i] * (1 - w) + self.y[i + 1] * w
        h = self.heading[i] * (1 - w) + self.heading[i + 1] * w
        return x, y, h

    def curvature_at(self, s) -> np.ndarray:
        i, w = self._index(s)
        return self.curvature[i] * (1 - w) + self.curvature[i + 1] * w

    def to_world(self, s, d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Road coordinates (s along, d left of the centre) -> world (x, y) and the road heading."""
        x, y, h = self.sample(s)
        d = np.asarray(d, np.float64)
        return x - d * np.sin(h), y + d * np.cos(h), h

    def to_road(self, x, y, s_guess, iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """World points -> (s, d) by Newton steps from a guess of s (good within a few metres)."""
        s = np.asarray(s_guess, np.float64).copy()
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        d = np.zeros_like(s)
        for _ in range(iterations):
            cx, cy, h = self.sample(s)
            c, sn = np.cos(h), np.sin(h)
            dx, dy = x - cx, y - cy
            s = np.clip(s + dx * c + dy * sn, 0.0, self.length)
            d = -dx * sn + dy * c
        return s, d


def smooth_curvature_profile(
    rng: np.random.Generator,
    length_m: float,
    ds: float,
    radius_range: tuple[float, float] = (60.0, 1000.0),
    straight_share: float = 0.35,
    segment_m: tuple[float, float] = (60.0, 220.0),
    ramp_m: tuple[float, float] = (25.0, 60.0),
    sharp_share: float = 0.3,
    lead_in_m: float = 40.0,
) -> np.ndarray:
    """A curvature profile of straights and curves, both directions, joined by smooth ramps.

    Each segment holds a constant curvature (0 for a straight; otherwise 1/R with R drawn log-uniform
    from the gentle part of `radius_range`, or from its sharp end with probability `sharp_share`);
    neighbouring segments blend with a raised-cosine ramp, so curvature and its slope are continuous
    (a driver never has to jump the wheel). The first `lead_in_m` metres are straight.
    """
    r_min, r_max = radius_range
    n = int(round(length_m / ds)) + 1
    s_knots, k_knots = [0.0, lead_in_m], [0.0, 0.0]
    s = lead_in_m
    while s < length_m + segment_m[1]:
        seg = rng.uniform(*segment_m)
        if rng.random() < straight_share:
            k = 0.0
        else:
            sharp = rng.random() < sharp_share
            lo, hi = (r_min, min(r_max, 3 * r_min)) if sharp else (min(r_max, 3 * r_min), r_max)
            radius = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
            k = rng.choice([-1.0, 1.0]) / radius
        ramp = rng.uniform(*ramp_m)
        s_knots += [s + ramp, s + ramp + seg]
        k_knots += [k, k]
        s += ramp + seg
    s_arr = np.arange(n) * ds
    # Piecewise linear through the knots, then eased: raised-cosine in each ramp.
    idx = np.searchsorted(s_knots, s_arr, side="right") - 1
    idx = np.clip(idx, 0, len(s_knots) - 2)
    s0 = np.asarray(s_knots)[idx]
    s1 = np.asarray(s_knots)[idx + 1]
    k0 = np.asarray(k_knots)[idx]
    k1 = np.asarray(k_knots)[idx + 1]
    w = np.clip((s_arr - s0) / np.maximum(s1 - s0, 1e-9), 0, 1)
    w = 0.5 - 0.5 * np.cos(np.pi * w)
    return k0 + (k1 - k0) * w
