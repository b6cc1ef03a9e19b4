"""Simulated night-sky matches: random attitudes, known intrinsics, Gaussian centroid noise.

Works backwards from the detector, like :mod:`starcal.lab.simulate`: star pixels are drawn
uniformly over the detector, turned into sensor-frame directions by the *true* model
(its camera model's ``unproject``; Brown by default), rotated to the sky by a random attitude per image, and
the centroids get noise.  A fraction of the matches can be made mismatches, as plate solvers
make them: the centroid belongs to another star, several px away from where the catalogue star
would be.  Everything random comes from one ``numpy.random.default_rng(seed)``.

Ground images (``site`` and ``times_utc``): each image's attitude maps the observed
East-North-Up frame to the sensor (boresight altitude uniform in ``alt_range_deg``, azimuth and
roll uniform); each star's direction is its *observed* altitude and azimuth, which astropy's
``AltAz`` frame (with the weather) turns back into the ICRS position a catalogue lists.  Times
without a site: the directions are geocentric apparent ones (astropy's ``GCRS`` at the image's
time), turned back into ICRS.  This goes from the detector to the catalogue, the opposite way
to the corrections of :mod:`.apparent`, and shares no code with them beyond astropy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..model.cameras import get_camera_model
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
#: The detector :data:`DEFAULT_TRUTH` belongs to, (width, height) px.
DEFAULT_RESOLUTION = (1024, 768)


def default_truth(resolution: tuple[int, int]) -> dict[str, float]:
    """:data:`DEFAULT_TRUTH` scaled to a detector of ``resolution`` (width, height) px.

    The same optics on another pixel grid: f in proportion to the width (the same horizontal
    field of view), the principal point as far from the detector's centre in proportion, and
    each distortion term scaled so that it moves the corresponding point by the same fraction
    of the detector (q1 by s⁻², q2 by s⁻⁴, p1 and p2 by s⁻¹, s = width / 1024).  Exactly
    :data:`DEFAULT_TRUTH` on the 1024x768 detector.
    """
    w, h = resolution
    if (w, h) == DEFAULT_RESOLUTION:
        return dict(DEFAULT_TRUTH)
    t, (w0, h0) = DEFAULT_TRUTH, DEFAULT_RESOLUTION
    s = w / w0
    return {"f": t["f"] * s,
            "u0": (w - 1) / 2 + (t["u0"] - (w0 - 1) / 2) * s,
            "v0": (h - 1) / 2 + (t["v0"] - (h0 - 1) / 2) * s,
            "q1": t["q1"] / s**2, "q2": t["q2"] / s**4, "p1": t["p1"] / s, "p2": t["p2"] / s}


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
    frame : str
        What :attr:`attitudes` map to the sensor: ``"icrs"`` (J2000), ``"gcrs"`` (geocentric
        apparent, times without a site) or ``"enu"`` (observed East-North-Up, ground images).
    site, weather : Site, Weather or None
        Of ground images.
    """

    matches: SkyMatches
    truth: Parameters
    attitudes: Array
    true_xy: Array
    noise_px: float
    mismatched: NDArray[np.bool_]
    frame: str = "icrs"
    site: Any = None
    weather: Any = None


def simulate_sky(n_images: int = 5, stars_per_image: int = 24, noise_px: float = 0.15, *,
                 resolution: tuple[int, int] = (1024, 768),
                 truth: Mapping[str, float] | None = None, seed: int | None = None,
                 margin_px: float = 5.0, mismatch_fraction: float = 0.0,
                 mismatch_px: tuple[float, float] = (5.0, 30.0),
                 times_utc: str | Sequence[str] | None = None, site=None, weather=None,
                 alt_range_deg: tuple[float, float] = (25.0, 70.0),
                 camera_model: str | None = None,
                 fov_deg: float | None = None) -> SkySimulation:
    """Simulate plate-solver matches of ``n_images`` images of random attitude.

    Parameters
    ----------
    n_images, stars_per_image : int
    noise_px : float
        Gaussian centroid noise σ per axis, px (>= 0).
    resolution : (int, int)
        Detector (width, height), px.
    truth : mapping, optional
        Intrinsics by MODEL.md name (pixel units); :func:`default_truth` of the resolution
        fills the rest.
    seed : int, optional
    margin_px : float
        Stars are drawn at least this far inside the detector's edge.
    mismatch_fraction : float
        Fraction of the matches (rounded to whole stars, chosen at random) whose centroid is
        moved by a random vector of length uniform in ``mismatch_px``, staying on the detector.
    mismatch_px : (float, float)
        Range of the mismatches' offsets, px.
    times_utc : str or sequence of str, optional
        Each image's time (ISO 8601 UTC), or one for all; the matches then have ``time_utc``.
    site : starcal.sky.apparent.Site, optional
        Ground images (needs ``times_utc``): see the module docstring.
    weather : starcal.sky.apparent.Weather, optional
        Of ground images (default ``Weather.at(site)``).
    alt_range_deg : (float, float)
        Boresight altitudes of ground images, deg, within [10, 90].
    camera_model : str, optional
        A :data:`starcal.model.cameras.CAMERA_MODELS` name (default ``"brown"``).  Other
        models' distortion defaults to zero unless ``truth`` gives it.
    fov_deg : float, optional
        Horizontal field of view across the width, deg: sets f through the model's
        undistorted projection (required for a model other than Brown unless ``truth`` gives
        f).  Stars are drawn over the detector where the model sees the sky (an all-sky
        image's circle).
    """
    if n_images < 1 or stars_per_image < 1:
        raise InputError("simulate_sky: n_images and stars_per_image must be at least 1")
    if not noise_px >= 0:
        raise InputError(f"simulate_sky: noise_px must be >= 0, got {noise_px!r}")
    if not 0.0 <= mismatch_fraction <= 1.0:
        raise InputError(f"simulate_sky: mismatch_fraction must be in [0, 1], got "
                         f"{mismatch_fraction!r}")
    rng = np.random.default_rng(seed)
    model = get_camera_model(camera_model)
    w, h = resolution
    brown = get_camera_model("brown")
    if model.max_field_rad <= brown.max_field_rad:
        # A pinhole-like model: the tetra3 camera's values of the terms it shares with Brown.
        t = {k: v for k, v in default_truth(resolution).items()
             if k in model.names and model.units[k] == brown.units[k]}
    else:
        t = {"u0": (w - 1) / 2.0, "v0": (h - 1) / 2.0}
        if fov_deg is None and "f" not in (truth or {}):
            raise InputError(f"simulate_sky: the {model.name} model needs fov_deg (or f in "
                             "truth)")
    if fov_deg is not None:
        if not 0.0 < fov_deg < 2.0 * np.degrees(model.max_field_rad):
            raise InputError(f"simulate_sky: fov_deg {fov_deg!r} must lie between 0 and "
                             f"{2 * np.degrees(model.max_field_rad):g} deg for {model.name}")
        t["f"] = model.focal_from_fov(np.radians(fov_deg) / 2.0, w / 2.0)
    t.update(truth or {})
    unknown = sorted(set(t) - set(model.names))
    if unknown:
        raise InputError(f"simulate_sky: the {model.name} model has no parameter "
                         f"{', '.join(unknown)}")
    params = sky_parameters(resolution, t["f"], free=(), camera_model=model.name).replace(**t)
    n = n_images * stars_per_image
    x, y, V = _stars_on_detector(params, n, resolution, margin_px, rng)
    times = _image_times(times_utc, n_images)
    if site is not None and times is None:
        raise InputError("simulate_sky: a site needs times_utc (ground images are taken at "
                         "some time)")
    if weather is not None and site is None:
        raise InputError("simulate_sky: weather needs a site")
    image = np.repeat(np.arange(n_images), stars_per_image)
    if site is None:
        R = random_rotations(rng, n_images)
        frame = "icrs" if times is None else "gcrs"
    else:
        lo, hi = alt_range_deg
        if not 10.0 <= lo <= hi <= 90.0:
            raise InputError(f"simulate_sky: alt_range_deg {alt_range_deg} must lie within "
                             "[10, 90] deg, low to high")
        alt = np.radians(rng.uniform(lo, hi, n_images))
        az = rng.uniform(0.0, 2 * np.pi, n_images)
        roll = rng.uniform(0.0, 2 * np.pi, n_images)
        R = np.stack([attitude_from_pointing(a, z, r) for a, z, r in zip(alt, az, roll)])
        frame = "enu"
    s = np.einsum("nji,nj->ni", R[image], V)  # Rᵀ V: sensor -> the attitudes' frame
    if frame == "icrs":
        ra, dec = vector_to_radec(s)
    else:
        ra, dec, weather = _catalogue_of(s, frame, [times[k] for k in image], site, weather)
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
    m = SkyMatches(image, names, xo, yo, ra, dec, source="simulation", time_utc=times)
    return SkySimulation(m, params, R, np.column_stack([x, y]), float(noise_px), bad, frame,
                         site, weather)


def _stars_on_detector(params: Parameters, n: int, resolution: tuple[int, int],
                       margin_px: float, rng: np.random.Generator):
    """``n`` pixels uniform over the detector (``margin_px`` inside its edge) where the true
    model has a direction, and those directions: (x, y, V (n, 3)).  For a narrow camera every
    pixel has one (one draw, as before models were records); an all-sky image's corners lie
    outside its circle, so draws there are replaced."""
    w, h = resolution
    x = rng.uniform(margin_px - 0.5, w - 0.5 - margin_px, n)
    y = rng.uniform(margin_px - 0.5, h - 0.5 - margin_px, n)
    V, ok = params.unproject(x, y)
    if params.camera_model == "brown":
        if not ok.all():
            raise InputError("simulate_sky: the true distortion cannot be inverted over the "
                             "detector")
        return x, y, V
    for _ in range(100):
        bad = np.flatnonzero(~ok)
        if not bad.size:
            return x, y, V
        x[bad] = rng.uniform(margin_px - 0.5, w - 0.5 - margin_px, bad.size)
        y[bad] = rng.uniform(margin_px - 0.5, h - 0.5 - margin_px, bad.size)
        V[bad], ok[bad] = params.unproject(x[bad], y[bad])
    raise InputError(f"simulate_sky: the true {params.camera_model} model sees the sky on "
                     "almost none of the detector")


def attitude_from_pointing(alt: float, az: float, roll: float) -> Array:
    """Rotation East-North-Up -> sensor with the optical axis (+z) at altitude ``alt`` and
    azimuth ``az`` (from North through East) and a ``roll`` about it (rad).

    At zero roll the sensor's +y (image rows, downwards) points away from the zenith, so the
    top of the image is the upper side of the sky.
    """
    c_alt = np.cos(alt)
    z = np.array([c_alt * np.sin(az), c_alt * np.cos(az), np.sin(alt)])
    up = np.array([0.0, 0.0, 1.0])
    y = -(up - (up @ z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    c, s = np.cos(roll), np.sin(roll)
    return np.stack([c * x + s * y, -s * x + c * y, z])  # rows: the sensor axes in ENU


def _image_times(times_utc, n_images: int) -> tuple[str, ...] | None:
    # One normalised ISO time per image, or None.
    if times_utc is None:
        return None
    from .data import parse_time_utc

    t = [times_utc] * n_images if isinstance(times_utc, str) else list(times_utc)
    if len(t) != n_images:
        raise InputError(f"simulate_sky: {len(t)} times for {n_images} images")
    return tuple(parse_time_utc(v, "simulate_sky") for v in t)


def _catalogue_of(v: Array, frame: str, times: list[str], site, weather):
    """ICRS RA, Dec (rad) of unit vectors ``v`` (N, 3) that are observed East-North-Up
    directions (``frame`` "enu", at ``site`` in ``weather``) or geocentric apparent ones
    ("gcrs"), each at its time: astropy's AltAz -> ICRS or GCRS -> ICRS, offline."""
    import warnings

    import astropy.units as u
    from astropy.coordinates import (GCRS, ICRS, AltAz, CartesianRepresentation, EarthLocation,
                                     SkyCoord)
    from astropy.time import Time
    from astropy.utils import iers

    with iers.conf.set_temp("auto_download", False), \
            iers.conf.set_temp("iers_degraded_accuracy", "warn"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # times beyond the bundled IERS table: extrapolated
        t = Time(times, format="isot", scale="utc")
        if frame == "enu":
            from .apparent import Weather

            weather = weather or Weather.at(site)
            alt = np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1]))
            az = np.arctan2(v[:, 0], v[:, 1])
            loc = EarthLocation.from_geodetic(site.lon_deg * u.deg, site.lat_deg * u.deg,
                                              site.height_m * u.m)
            c = SkyCoord(alt=alt * u.rad, az=az * u.rad, frame=AltAz(
                obstime=t, location=loc, pressure=weather.pressure_hpa * u.hPa,
                temperature=weather.temperature_c * u.deg_C,
                relative_humidity=weather.relative_humidity,
                obswl=weather.wavelength_um * u.micron))
        else:
            c = SkyCoord(CartesianRepresentation(v.T * u.one), frame=GCRS(obstime=t))
        ic = c.transform_to(ICRS())
    return np.mod(ic.ra.to_value(u.rad), 2 * np.pi), ic.dec.to_value(u.rad), weather
