"""Centroids on simulated stars (bias, and σ against the real scatter), and the catalogue
matching rules of more stars."""

from __future__ import annotations

import math

import numpy as np

from starcal.io.images import Image
from starcal.model import camera
from starcal.imaging import centroids as C
from starcal.imaging import morestars as MS
from starcal.sky.init import sky_parameters


def _star_field(rng, xy, flux=20000.0, fwhm=1.7, bg=500.0, noise=20.0, shape=(64, 96)):
    """Pixel-sampled Gaussian stars on a flat background with Gaussian noise."""
    H, W = shape
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    s = fwhm / C.FWHM_PER_SIGMA
    img = np.full(shape, bg)
    for x, y in xy:
        img += flux / (2 * math.pi * s * s) * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * s * s))
    img += rng.normal(0, noise, shape)
    return img


def _image(data, saturation=np.inf):
    return Image(data, data >= saturation, saturation, -64, 1, "sim")


def test_gaussian_is_unbiased_and_its_sigma_matches_the_scatter(rng):
    # 300 stars at random sub-pixel positions, one per image.  The fit model is the truth
    # (a point-sampled Gaussian), so the errors should be unbiased and scatter as its σ says.
    err, sig = [], []
    for _ in range(300):
        x, y = 40 + rng.uniform(-0.5, 0.5), 30 + rng.uniform(-0.5, 0.5)
        c = C.measure("gaussian", _image(_star_field(rng, [(x, y)])), [x + 0.6], [y - 0.4])
        assert c.ok[0]
        err.append((c.x[0] - x, c.y[0] - y))
        sig.append(c.sigma[0])
    err, sig = np.asarray(err), np.asarray(sig)
    # Mean error within 4 standard errors of 0 (300 stars).
    assert np.all(np.abs(err.mean(axis=0)) < 4 * err.std(axis=0) / math.sqrt(300))
    # σ says the real scatter to 15 % (the ratio's sampling sd at 600 components is ~3 %;
    # the covariance is linearised).
    ratio = np.sqrt(np.mean(err ** 2)) / np.sqrt(np.mean(sig ** 2))
    assert 0.85 < ratio < 1.15, ratio


def test_saturated_stars_are_refused_and_sep_measures_the_rest(rng):
    data = _star_field(rng, [(30.3, 30.7), (70.2, 25.4)])
    data[30, 30] = 65535.0  # a saturated core on the first star
    im = _image(data, saturation=65535.0)
    g = C.measure("gaussian", im, [30.3, 70.2], [30.7, 25.4])
    assert not g.ok[0] and g.n_saturated[0] >= 1 and g.ok[1]
    w = C.measure("sep", im, [30.0, 70.0], [31.0, 25.0])
    assert not w.ok[0] and w.ok[1]
    # Windowed centroids of an undersampled star carry a pixel-phase bias; 0.15 px bounds it
    # here (FWHM 1.7 px, SNR ~ 200).
    assert math.hypot(w.x[1] - 70.2, w.y[1] - 25.4) < 0.15
    s = C.measure("solver", im, [30.0, 70.0], [31.0, 25.0])
    assert s.ok.all() and np.isnan(s.sigma).all()


def test_project_is_the_camera_model():
    p = sky_parameters((1024, 768), 5000.0, free=("f",)).replace(q1=4e-9, u0=520.0, v0=380.0)
    ra = np.array([0.5, 1.0, 359.5])
    dec = np.array([0.2, -0.8, 1.0])
    a, d = np.radians(ra), np.radians(dec)
    V = np.column_stack([np.cos(d) * np.cos(a), np.cos(d) * np.sin(a), np.sin(d)])
    # With R = I the optical axis is the celestial pole: the star at Dec -0.8 is behind.
    x, _ = MS.project(p, np.eye(3), ra, dec)
    assert list(np.isnan(x)) == [False, True, False]
    # An axis at RA 0, Dec 0 (J2000 +x is the sensor's +z): the camera model itself.
    R = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    x, y = MS.project(p, R, ra, dec)
    ex, ey = camera.project(V @ R.T, *p.intrinsics())
    np.testing.assert_allclose(np.column_stack([x, y]), np.column_stack([ex, ey]), atol=1e-9)


def test_matching_rules():
    res = (200, 100)
    # 0: isolated, matched.  1 and 2: a blend (1 mag apart, 3 px).  3: detection 2 px off.
    # 4: two detections nearby (ambiguous).  5: near the edge.
    px = np.array([50.0, 100.0, 103.0, 150.0, 20.0, 2.0])
    py = np.array([50.0, 50.0, 50.0, 20.0, 80.0, 50.0])
    mag = np.array([7.0, 7.0, 8.0, 7.0, 7.0, 7.0])
    det = MS.Detections(np.array([50.3, 100.2, 152.0, 20.1, 23.0, 2.1]),
                        np.array([49.8, 50.1, 20.0, 80.0, 80.0, 50.0]), np.ones(6))
    c = MS.match_catalogue(px, py, mag, det, res)
    assert list(c.cat_index) == [0] and list(c.det_index) == [0]


def test_magnitude_check():
    flux = 10 ** (-0.4 * (np.arange(8) + 2.0 - 20.0))
    mag = np.arange(8) + 2.0
    flux[3] *= 100.0  # 5 mag too bright: a blend or a wrong star
    assert list(np.flatnonzero(MS.magnitude_outliers(flux, mag))) == [3]
    assert not MS.magnitude_outliers(flux[:4], mag[:4]).any()  # too few to judge
