"""Simulated night-sky matches: random attitudes, known intrinsics, Gaussian centroid noise.

Works backwards from the detector, like :mod:`starcal.lab.simulate`: star pixels are drawn
uniformly over the detector, turned into sensor-frame directions by the *true* model
(:func:`starcal.model.camera.unproject`), rotated to the sky by a random attitude per image, and
the centroids get noise.  A fraction of the matches can be made mismatches, as plate solvers
make them: the centroid belongs to another star, several px away from where the catalogue star
would be.  Everything random comes from one ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..model import camera
from ..model.parameters import Parameters
from ..model.rotations import random_rotations
from .data import SkyMatches, vector_to_radec
from .init import sky_parameters

Array = NDArray[np.float64]

#: Intrinsics like the real camera of ``shared/data/nightsky`` (its ``q1`` fit, 1024x768 px,
#: f for an 11.4 deg field), with small q2, p1, p2 that move the corners by about 0.1 px.
#: Pixel units: f, u0, v0 px; q1 px⁻²; q2 px⁻⁴; p1, p2 px⁻¹.
DEFAULT_TRUTH = {"f": 5114.4, "u0": 511.1, "v0": 386.6, "q1": 3.44e-9, "q2": 1.0e-15,
                 "p1": 2.0e-7, "p2": -1.0e-7}


@dataclass(frozen=True)
class SkySimulation:
    """Simulated matches and the truth they were made with.

    Attributes
    ----------
    matches : SkyMatches
    truth : Parameters
        True intrinsics (pixel units).
    attitudes : ndarray, shape (K, 3, 3)
        True rotations celestial -> sensor.
    true_xy : ndarray, shape (N, 2)
        Noise-free centroids, px.
    noise_px : float
        Centroid σ per axis, px.
    mismatched : ndarray of bool, shape (N,)
        The matches whose centroid belongs to another star.
    """

    matches: SkyMatches
    truth: Parameters
    attitudes: Array
    true_xy: Array
    noise_px: float
    mismatched: NDArray[np.bool_]


def simulate_sky(n_images: int = 5, stars_per_image: int = 24, noise_px: float = 0.15, *,
                 resolution: tuple[int, int] = (1024, 768),
                 truth: Mapping[str, float] | None = None, seed: int | None = None,
                 margin_px: float = 5.0, mismatch_fraction: float = 0.0,
                 mismatch_px: tuple[float, float] = (5.0, 30.0)) -> SkySimulation:
    """Simulate plate-solver matches of ``n_images`` images of random attitude.

    Parameters
    ----------
    n_images, stars_per_image : int
    noise_px : float
        Gaussian centroid noise σ per axis, px (>= 0).
    resolution : (int, int)
        Detector (width, height), px.
    truth : mapping, optional
        Intrinsics by MODEL.md name (pixel units); :data:`DEFAULT_TRUTH` fills the rest.
    seed : int, optional
    margin_px : float
        Stars are drawn at least this far inside the detector's edge.
    mismatch_fraction : float
        Fraction of the matches (rounded to whole stars, chosen at random) whose centroid is
        moved by a random vector of length uniform in ``mismatch_px``, staying on the detector.
    mismatch_px : (float, float)
        Range of the mismatches' offsets, px.
    """
    if n_images < 1 or stars_per_image < 1:
        raise InputError("simulate_sky: n_images and stars_per_image must be at least 1")
    if not noise_px >= 0:
        raise InputError(f"simulate_sky: noise_px must be >= 0, got {noise_px!r}")
    if not 0.0 <= mismatch_fraction <= 1.0:
        raise InputError(f"simulate_sky: mismatch_fraction must be in [0, 1], got "
                         f"{mismatch_fraction!r}")
    rng = np.random.default_rng(seed)
    t = dict(DEFAULT_TRUTH)
    t.update(truth or {})
    params = sky_parameters(resolution, t["f"], free=()).replace(**t)
    w, h = resolution
    n = n_images * stars_per_image
    x = rng.uniform(margin_px - 0.5, w - 0.5 - margin_px, n)
    y = rng.uniform(margin_px - 0.5, h - 0.5 - margin_px, n)
    un = camera.unproject(x, y, *params.intrinsics())
    if not un.converged.all():
        raise InputError("simulate_sky: the true distortion cannot be inverted over the detector")
    R = random_rotations(rng, n_images)
    image = np.repeat(np.arange(n_images), stars_per_image)
    s = np.einsum("nji,nj->ni", R[image], un.V)  # Rᵀ V: sensor -> sky
    ra, dec = vector_to_radec(s)
    xo = x + rng.normal(0.0, noise_px, n) if noise_px > 0 else x.copy()
    yo = y + rng.normal(0.0, noise_px, n) if noise_px > 0 else y.copy()
    bad = np.zeros(n, dtype=bool)
    n_bad = int(round(mismatch_fraction * n))
    if n_bad:  # (no draw otherwise: clean simulations keep their numbers for a seed)
        bad[rng.choice(n, n_bad, replace=False)] = True
    for i in np.flatnonzero(bad):
        while True:  # another star, mismatch_px away, still on the detector
            d = rng.uniform(*mismatch_px)
            a = rng.uniform(0.0, 2.0 * np.pi)
            xi, yi = xo[i] + d * np.cos(a), yo[i] + d * np.sin(a)
            if -0.5 <= xi <= w - 0.5 and -0.5 <= yi <= h - 0.5:
                xo[i], yo[i] = xi, yi
                break
    names = tuple(f"sim{k:02d}" for k in range(n_images))
    m = SkyMatches(image, names, xo, yo, ra, dec, source="simulation")
    return SkySimulation(m, params, R, np.column_stack([x, y]), float(noise_px), bad)
