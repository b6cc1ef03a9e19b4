"""Apparent places: where a camera on the ground (or at the geocentre) sees catalogue stars.

No astronomy is written here: astropy does it (and ERFA through it).  Catalogue positions are
ICRS (J2000) directions without proper motion or parallax.

- **Time and site** (a ``time_utc`` column and ``--site``): each star's observed direction at
  its image's time from astropy's ``AltAz`` frame (precession-nutation, annual and diurnal
  aberration, light deflection, polar motion and UT1 from the IERS tables, refraction from the
  weather: pressure, temperature, relative humidity, wavelength), as an East-North-Up unit
  vector ``(cos alt sin az, cos alt cos az, sin alt)``.  Each image's attitude then maps the
  observed ENU frame to the sensor (frame ``"enu"``).
- **Time only**: the geocentric apparent direction (astropy's ``GCRS`` at the image's time:
  annual aberration, up to 20.5″, and light deflection; J2000 axes).  Worth applying: the
  annual aberration is a 1e-4 change of scale along the apex that the attitudes cannot absorb
  (it moved the refraction fit's f by 0.3 px = 0.5 stderr on the real tetra3 images, measured
  in the research prototype).  Refraction and diurnal aberration stay uncorrected (frame
  ``"gcrs"``); ``--refraction fit`` can fit the refraction.
- **Neither**: nothing is applied (frame ``"icrs"``), and the result says that refraction and
  aberration were not corrected.

astropy runs offline: the IERS tables are the bundled ``astropy-iers-data`` (downloads are
switched off for the transforms).  A time beyond the bundled table (it reaches to about a year
after the astropy-iers-data release) gets a warning in the result, not an error: polar motion
and UT1−UTC are then extrapolated, which moves the observed places by up to about 2.5 arcsec,
nearly a rigid rotation that each image's attitude absorbs (6 mas left after the best rotation
of the whole sky, measured).  With more than :data:`INTERPOLATE_ABOVE` distinct image times the
astrometry context is interpolated on a 300 s grid (astropy's ``ErfaAstromInterpolator``: 0.05
µas from the exact transform, 40 times faster for 10,000 times).

Units: angles in rad inside; the site in degrees (east-positive longitude) and metres, the
weather in hPa, °C, 0–1 and µm.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..metrics import ARCSEC_PER_RAD

Array = NDArray[np.float64]

#: More distinct image times than this: the astrometry context is interpolated (300 s grid).
INTERPOLATE_ABOVE = 100
#: Step of that interpolation, s.
INTERPOLATE_S = 300.0
#: The weather assumed where an option is not given (10 °C, 50 % humidity, V band); the
#: pressure is the ISO standard atmosphere's at the site's height.
DEFAULT_TEMPERATURE_C = 10.0
DEFAULT_HUMIDITY = 0.5
DEFAULT_WAVELENGTH_UM = 0.55
#: What can be corrected, in the words results use.
EFFECTS = ("precession-nutation", "annual aberration", "diurnal aberration",
           "light deflection", "polar motion", "refraction")


@dataclass(frozen=True)
class Site:
    """An observer: geodetic latitude and longitude (deg, east positive), height (m, WGS84).

    Raises
    ------
    InputError
        Latitude outside [−90, 90], longitude outside [−180, 180], height outside
        [−1000, 20000] m, or not finite.
    """

    lat_deg: float
    lon_deg: float
    height_m: float = 0.0

    def __post_init__(self) -> None:
        for name, v, lo, hi, unit in (("latitude", self.lat_deg, -90, 90, "deg"),
                                      ("longitude", self.lon_deg, -180, 180,
                                       "deg, east positive"),
                                      ("height", self.height_m, -1000, 20000, "m")):
            if not (math.isfinite(v) and lo <= v <= hi):
                raise InputError(f"--site: {name} {v:g} is outside [{lo}, {hi}] {unit}")

    @classmethod
    def parse(cls, text: str, option: str = "--site") -> "Site":
        """``LAT,LON[,HEIGHT_M]`` (deg, deg east positive, m)."""
        parts = [p.strip() for p in text.split(",")]
        if len(parts) not in (2, 3):
            raise InputError(f"{option} {text!r}: expected LAT,LON[,HEIGHT_M] (deg, deg east "
                             "positive, m), e.g. 52.0,4.4,10")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise InputError(f"{option} {text!r}: LAT,LON[,HEIGHT_M] must be numbers") from None
        try:
            return cls(*vals)
        except InputError as e:
            raise InputError(f"{option} {text}: {str(e).split(': ', 1)[1]}") from None

    def as_dict(self) -> dict[str, float]:
        return {"lat_deg": self.lat_deg, "lon_deg": self.lon_deg, "height_m": self.height_m}


def standard_pressure_hpa(height_m: float) -> float:
    """The ISO standard atmosphere's pressure at ``height_m`` (hPa), the default weather's."""
    return 1013.25 * (1.0 - 2.25577e-5 * height_m) ** 5.25588


@dataclass(frozen=True)
class Weather:
    """Refraction conditions: pressure (hPa; 0 switches refraction off), temperature (°C),
    relative humidity (0–1), observing wavelength (µm).

    Raises
    ------
    InputError
        A value outside pressure [0, 1100] hPa, temperature [−90, 60] °C, humidity [0, 1],
        wavelength [0.3, 2] µm (ERFA's optical model was tested at 0.4–2 µm), or not finite.
    """

    pressure_hpa: float = 1013.25
    temperature_c: float = DEFAULT_TEMPERATURE_C
    relative_humidity: float = DEFAULT_HUMIDITY
    wavelength_um: float = DEFAULT_WAVELENGTH_UM

    def __post_init__(self) -> None:
        for opt, v, lo, hi in (("--pressure-hpa", self.pressure_hpa, 0, 1100),
                               ("--temperature-c", self.temperature_c, -90, 60),
                               ("--humidity", self.relative_humidity, 0, 1),
                               ("--wavelength-um", self.wavelength_um, 0.3, 2.0)):
            if not (math.isfinite(v) and lo <= v <= hi):
                raise InputError(f"{opt} {v:g} is outside [{lo:g}, {hi:g}]")

    @classmethod
    def at(cls, site: Site, pressure_hpa: float | None = None,
           temperature_c: float | None = None, relative_humidity: float | None = None,
           wavelength_um: float | None = None) -> "Weather":
        """The weather given, with the defaults for the rest (the pressure of the standard
        atmosphere at the site's height)."""
        return cls(standard_pressure_hpa(site.height_m) if pressure_hpa is None else pressure_hpa,
                   DEFAULT_TEMPERATURE_C if temperature_c is None else temperature_c,
                   DEFAULT_HUMIDITY if relative_humidity is None else relative_humidity,
                   DEFAULT_WAVELENGTH_UM if wavelength_um is None else wavelength_um)

    def refraction_constants_arcsec(self) -> tuple[float, float]:
        """ERFA's ``A``, ``B`` of ``δz = A tan z + B tan³ z`` for this weather, arcsec."""
        import erfa

        a, b = erfa.refco(self.pressure_hpa, self.temperature_c, self.relative_humidity,
                          self.wavelength_um)
        return float(a) * ARCSEC_PER_RAD, float(b) * ARCSEC_PER_RAD

    def as_dict(self) -> dict[str, float]:
        return {"pressure_hpa": self.pressure_hpa, "temperature_c": self.temperature_c,
                "relative_humidity": self.relative_humidity,
                "wavelength_um": self.wavelength_um}


@dataclass(frozen=True)
class ApparentPlaces:
    """The stars' directions after the corrections, and what was corrected.

    Attributes
    ----------
    frame : {"gcrs", "enu"}
        The directions' frame (:data:`starcal.sky.problem.FRAMES`).
    directions : ndarray, shape (N, 3)
        Unit vectors, one per star.
    applied, not_corrected : tuple of str
        Of :data:`EFFECTS`.
    site : Site or None
    weather : Weather or None
    refraction_arcsec : float or None
        ERFA's refraction constant A of the weather (refraction at 45° zenith distance).
    notes : tuple of str
        Warnings of the transforms (times beyond the IERS table).
    """

    frame: str
    directions: Array
    applied: tuple[str, ...]
    not_corrected: tuple[str, ...]
    site: Site | None = None
    weather: Weather | None = None
    refraction_arcsec: float | None = None
    notes: tuple[str, ...] = ()

    def subset(self, index) -> "ApparentPlaces":
        """The same corrections for the stars ``index``."""
        return replace(self, directions=self.directions[index])

    def describe(self) -> str:
        """One line for the command's output."""
        what = ", ".join(self.applied) if self.applied else "nothing"
        where = ("observed East-North-Up at each image's time and site" if self.frame == "enu"
                 else "geocentric apparent directions at each image's time, J2000 axes")
        text = f"apparent places: {what} applied ({where})"
        if self.site is not None:
            s = self.site
            text += f"; site {s.lat_deg:g}, {s.lon_deg:g} deg, {s.height_m:g} m"
        if self.weather is not None and "refraction" in self.applied:
            w = self.weather
            text += (f"; weather {w.pressure_hpa:.1f} hPa, {w.temperature_c:g} C, humidity "
                     f"{w.relative_humidity:g}, {w.wavelength_um:g} um (refraction constant "
                     f"{self.refraction_arcsec:.1f} arcsec)")
        if self.not_corrected:
            text += f"; not corrected: {', '.join(self.not_corrected)}"
        return text

    def boresights(self, vectors: Array, times: Sequence[str]) -> tuple[Array, Array | None]:
        """ICRS RA/Dec (K, 2) rad of directions given in :attr:`frame` at each image's time,
        and, in the ``"enu"`` frame, their observed altitude and azimuth (K, 2) rad."""
        import astropy.units as u

        v = np.asarray(vectors, dtype=float)
        with _offline():  # (its warnings were said once already, for the stars)
            ic, altaz = _to_icrs(v, self.frame, _times(times), self.site, self.weather)
        return np.column_stack([ic.ra.to_value(u.rad), ic.dec.to_value(u.rad)]), altaz


def frame_to_icrs(vectors: ArrayLike, frame: str, time_utc: str, site: Site | None = None,
                  weather: Weather | None = None) -> tuple[Array, tuple[str, ...]]:
    """ICRS unit vectors of directions given in an attitude frame at one time: the way back
    from the apparent places of :func:`apparent_places`.

    ``"enu"``: observed East-North-Up directions at ``site`` in ``weather`` (astropy's
    ``AltAz`` -> ``ICRS``: refraction, diurnal and annual aberration, light deflection,
    precession-nutation and polar motion undone); ``"gcrs"``: geocentric apparent directions
    (``GCRS`` -> ``ICRS``); ``"icrs"``: the vectors, normalised.  astropy's way back inverts
    its way there to better than 1 mas (measured: 0.75 mas over altitudes 20–85°, 7e-8″ for
    GCRS).

    Parameters
    ----------
    vectors : array_like, shape (N, 3)
    frame : {"icrs", "gcrs", "enu"}
    time_utc : str
        ISO 8601 UTC (``2019-07-29T20:47:26.000000``); not used for ``"icrs"``.
    site, weather : Site, Weather
        Of ``"enu"`` (``weather`` default :meth:`Weather.at` the site).

    Returns
    -------
    directions : ndarray, shape (N, 3)
        ICRS unit vectors.
    notes : tuple of str
        Warnings of the transform (a time beyond the bundled IERS table).
    """
    import astropy.units as u
    from astropy.time import Time

    v = np.asarray(vectors, dtype=float)
    if frame == "icrs":
        return v / np.linalg.norm(v, axis=1, keepdims=True), ()
    if frame not in ("gcrs", "enu"):
        raise ValueError(f"unknown attitude frame {frame!r}")
    if frame == "enu" and site is None:
        raise ValueError("the enu frame needs a site")
    with _offline() as off:
        t = Time(time_utc, format="isot", scale="utc")
        ic, _ = _to_icrs(v, frame, t, site, (weather or Weather.at(site)) if site else None)
        notes = off.notes(t)
    xyz = ic.cartesian.xyz.to_value(u.one).T
    return xyz / np.linalg.norm(xyz, axis=1, keepdims=True), notes


def _to_icrs(v: Array, frame: str, t, site, weather):
    # Directions v (N, 3) in frame "enu" or "gcrs" at times t -> astropy ICRS coordinates, and
    # in "enu" their altitude and azimuth (N, 2) rad (inside _offline).
    import astropy.units as u
    from astropy.coordinates import ICRS, SkyCoord

    if frame == "enu":
        alt = np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1]))
        az = np.mod(np.arctan2(v[:, 0], v[:, 1]), 2 * math.pi)
        c = SkyCoord(alt=alt * u.rad, az=az * u.rad, frame=_altaz(t, site, weather))
        altaz = np.column_stack([alt, az])
    else:
        from astropy.coordinates import GCRS, CartesianRepresentation

        c = SkyCoord(CartesianRepresentation(v.T * u.one), frame=GCRS(obstime=t))
        altaz = None
    return c.transform_to(ICRS()), altaz


def apparent_places(matches, site: Site | None = None, weather: Weather | None = None, *,
                    times_hint: str = "times not in UTC?"):
    """``matches`` with the apparent places its times and ``site`` allow (module docstring).

    Parameters
    ----------
    matches : SkyMatches
        With ``time_utc`` where the file gave times.
    site : Site, optional
    weather : Weather, optional
        Default :meth:`Weather.at` the site.
    times_hint : str
        What the message of stars below the horizon suggests about the times (images: a
        camera clock on local time).

    Returns
    -------
    SkyMatches
        A copy with ``apparent`` set (its ``directions`` in the new frame), or ``matches`` as
        it is without times.

    Raises
    ------
    InputError
        A site without times; stars below the horizon at their time and site (a wrong site, or
        times that are not UTC).
    """
    times = matches.time_utc
    if times is None:
        if site is not None:
            raise InputError(f"{matches.source}: --site needs the time of each image (a "
                             "time_utc column, ISO 8601 UTC)")
        return matches
    if site is None:
        dirs, notes = _gcrs(matches.ra, matches.dec, times, matches.image)
        app = ApparentPlaces("gcrs", dirs, *effects("gcrs"), notes=notes)
        return matches.with_apparent(app)
    weather = weather or Weather.at(site)
    alt, az, notes = _observed(matches.ra, matches.dec, times, matches.image, site, weather)
    low = np.flatnonzero(alt < 0)
    if low.size:
        i = int(low[0])
        raise InputError(f"{matches.row_label(i)}: this star is {math.degrees(alt[i]):.1f} deg "
                         f"below the horizon at its image's time "
                         f"{times[matches.image[i]].replace('.000000', '')} UTC "
                         f"from the site {site.lat_deg:g}, {site.lon_deg:g} ({low.size} such "
                         f"star(s)); wrong --site (longitude east positive) or {times_hint}")
    dirs = enu_from_altaz(alt, az)
    refr = weather.pressure_hpa > 0
    app = ApparentPlaces("enu", dirs, *effects("enu", weather), site, weather,
                         weather.refraction_constants_arcsec()[0] if refr else None, notes)
    return matches.with_apparent(app)


def effects(frame: str, weather: "Weather | None" = None) -> tuple[tuple[str, ...],
                                                                   tuple[str, ...]]:
    """``(applied, not_corrected)`` (of :data:`EFFECTS`) of directions in ``frame``.

    ``"icrs"``: catalogue places, nothing applied; ``"gcrs"``: geocentric apparent (annual
    aberration and light deflection); ``"enu"``: observed from a site, everything, refraction
    only where ``weather`` has air (pressure > 0).
    """
    if frame == "icrs":
        return (), ("refraction", "annual aberration", "diurnal aberration")
    if frame == "gcrs":
        return ("annual aberration", "light deflection"), ("refraction", "diurnal aberration")
    refr = weather is None or weather.pressure_hpa > 0
    return (tuple(e for e in EFFECTS if refr or e != "refraction"),
            () if refr else ("refraction",))


# -- astropy ----------------------------------------------------------------------------------
class _offline:
    """No downloads while astropy works (the bundled IERS tables only), and its warnings
    (and ERFA's) caught: :meth:`notes` says them in one sentence each."""

    def __enter__(self):
        from astropy.utils import iers

        self._cm = [iers.conf.set_temp("auto_download", False),
                    iers.conf.set_temp("iers_degraded_accuracy", "warn"),
                    warnings.catch_warnings(record=True)]
        self._cm[0].__enter__()
        self._cm[1].__enter__()
        self.caught = self._cm[2].__enter__()
        warnings.simplefilter("always")
        return self

    def __exit__(self, *exc):
        for cm in reversed(self._cm):
            cm.__exit__(*exc)
        return False

    def notes(self, t) -> tuple[str, ...]:
        """The caught warnings about times ``t`` (astropy Time) as notes."""
        return _notes(self.caught, t)


#: The Sun above this altitude (deg) brightens the sky past astronomical twilight's end.
TWILIGHT_SUN_ALT_DEG = -12.0


def sun_altitudes_deg(times: Sequence[str], site: Site) -> Array:
    """The Sun's altitude (deg, geometric: no refraction) at ``site`` at each UTC time, from
    astropy's ``get_sun`` (offline: the bundled IERS tables)."""
    import astropy.units as u
    from astropy.coordinates import AltAz, EarthLocation, get_sun

    with _offline():
        t = _times(times)
        loc = EarthLocation.from_geodetic(site.lon_deg * u.deg, site.lat_deg * u.deg,
                                          site.height_m * u.m)
        alt = get_sun(t).transform_to(AltAz(obstime=t, location=loc)).alt.deg
    return np.atleast_1d(np.asarray(alt, dtype=float))


def _times(times: Sequence[str]):
    from astropy.time import Time

    return Time(list(times), format="isot", scale="utc")


def _altaz(t, site: Site, weather: Weather):
    import astropy.units as u
    from astropy.coordinates import AltAz, EarthLocation

    loc = EarthLocation.from_geodetic(site.lon_deg * u.deg, site.lat_deg * u.deg,
                                      site.height_m * u.m)
    return AltAz(obstime=t, location=loc, pressure=weather.pressure_hpa * u.hPa,
                 temperature=weather.temperature_c * u.deg_C,
                 relative_humidity=weather.relative_humidity,
                 obswl=weather.wavelength_um * u.micron)


def _transform(ra: Array, dec: Array, frame, n_times: int):
    # ICRS -> frame (inside _offline), interpolating the astrometry context for many times.
    import astropy.units as u
    from astropy.coordinates import SkyCoord
    from astropy.coordinates.erfa_astrom import ErfaAstrom, ErfaAstromInterpolator, erfa_astrom

    c = SkyCoord(ra=np.asarray(ra) * u.rad, dec=np.asarray(dec) * u.rad, frame="icrs")
    provider = (ErfaAstromInterpolator(INTERPOLATE_S * u.s) if n_times > INTERPOLATE_ABOVE
                else ErfaAstrom())
    with erfa_astrom.set(provider):
        return c.transform_to(frame)


def _notes(caught, t) -> tuple[str, ...]:
    # astropy's and ERFA's warnings in one sentence each (they name source lines otherwise).
    from astropy.utils import iers

    texts = " ".join(str(w.message) for w in caught)
    notes = []
    if "IERS" in texts or "polar motion" in texts or "UT1" in texts or "dubious" in texts:
        table = iers.earth_orientation_table.get()
        try:
            from astropy.time import Time

            end = Time(table["MJD"][-1], format="mjd").iso[:10]
        except Exception:  # pragma: no cover - an unexpected table layout
            end = "its last entry"
        latest = t.max().iso[:10] if not t.isscalar else t.iso[:10]
        notes.append(f"image times up to {latest} lie beyond the bundled IERS table (to {end}; "
                     "no downloads): polar motion and UT1-UTC are extrapolated, which moves the "
                     "apparent places by up to about 2.5 arcsec, nearly a rotation that each "
                     "image's attitude absorbs")
    return tuple(notes)


def _observed(ra, dec, times, image, site: Site, weather: Weather):
    import astropy.units as u

    with _offline() as off:
        t = _times(times)
        aa = _transform(ra, dec, _altaz(t[np.asarray(image)], site, weather), len(set(times)))
        notes = off.notes(t)
    return aa.alt.to_value(u.rad), np.mod(aa.az.to_value(u.rad), 2 * math.pi), notes


def observed_shifted(ra: ArrayLike, dec: ArrayLike, times: Sequence[str], image: ArrayLike,
                     site: Site, weather: Weather, shifts_s: ArrayLike) -> tuple[Array, Array]:
    """The stars' observed places with every image's time shifted by each of ``shifts_s``.

    One astropy transform for all shifts (the astrometry context interpolated, as for many
    times); what :mod:`.clock` compares to find a clock off by whole hours.

    Parameters
    ----------
    ra, dec : array_like, shape (N,)
        ICRS catalogue places, rad.
    times : sequence of str, length K
        Each image's time, ISO 8601 UTC.
    image : array_like of int, shape (N,)
    site, weather : Site, Weather
    shifts_s : array_like, shape (H,)
        Added to every time, s.

    Returns
    -------
    enu : ndarray, shape (H, N, 3)
        East-North-Up unit vectors.
    alt : ndarray, shape (H, N)
        Observed altitudes, rad.
    """
    import astropy.units as u
    from astropy.time import TimeDelta

    shifts = np.asarray(shifts_s, dtype=float).reshape(-1)
    ra, dec = np.asarray(ra, dtype=float), np.asarray(dec, dtype=float)
    H, N = shifts.size, ra.size
    with _offline():
        t = _times(times)[np.asarray(image)]
        tt = t[None, :] + TimeDelta(np.repeat(shifts[:, None], N, axis=1), format="sec")
        aa = _transform(np.tile(ra, H), np.tile(dec, H), _altaz(tt.ravel(), site, weather),
                        H * len(set(times)))
    alt = aa.alt.to_value(u.rad).reshape(H, N)
    az = np.mod(aa.az.to_value(u.rad), 2 * math.pi).reshape(H, N)
    return enu_from_altaz(alt, az), alt


def _gcrs(ra, dec, times, image):
    from astropy.coordinates import GCRS

    with _offline() as off:
        t = _times(times)
        g = _transform(ra, dec, GCRS(obstime=t[np.asarray(image)]), len(set(times)))
        notes = off.notes(t)
    xyz = g.cartesian.xyz.value.T
    return xyz / np.linalg.norm(xyz, axis=1, keepdims=True), notes


def apparent_place_json(result) -> dict:
    """The calibration file's ``apparent_place`` block of a night-sky result.

    ``applied`` and ``not_corrected`` (of :data:`EFFECTS`), ``attitude_frame`` (the frame each
    attitude maps to the sensor), ``times`` (how many images had one), ``site`` and
    ``weather`` (where apparent places came from them), ``refraction`` (``"weather"``,
    ``"fit"`` or ``"none"``) and ``refraction_constant_arcsec``: ERFA's constant of the weather,
    or the fitted one with ``refraction_constant_stderr_arcsec`` and the fitted ``zenith``
    (RA and Dec with their stderr, deg, in the axes of the star directions: about the local
    sidereal time and the site's latitude), ``notes`` (warnings of the transforms).
    """
    sky = result.details
    app = sky.apparent
    fitted = "refraction" in result.params
    if app is None:
        applied: list[str] = ["refraction"] if fitted else []
        not_corrected = [e for e in effects("icrs")[1] if e not in applied]
    else:
        applied = list(app.applied) + (["refraction"] if fitted else [])
        not_corrected = [e for e in app.not_corrected if not (fitted and e == "refraction")]
    out = place_json(sky.frame, applied, not_corrected, result.data.time_utc,
                     None if app is None else app.site, None if app is None else app.weather)
    if fitted:
        out["refraction"] = "fit"
        out["refraction_constant_arcsec"] = result.params["refraction"]
        out["refraction_constant_stderr_arcsec"] = result.stderr.get("refraction")
        names = [n for n in result.params if n.startswith("zenith_ra")]
        out["zenith"] = [{"group": g, "ra_deg": result.params[n],
                          "ra_stderr_deg": result.stderr.get(n),
                          "dec_deg": result.params[n.replace("_ra", "_dec")],
                          "dec_stderr_deg": result.stderr.get(n.replace("_ra", "_dec"))}
                         for g, n in enumerate(names)]
        out["model"] = ("each star displaced towards the zenith by atan(R tan z), z its zenith "
                        "distance; the zenith's RA and Dec are in the axes of the star "
                        "directions (about the local sidereal time and the latitude)")
    elif app is not None and "refraction" in app.applied:
        out["refraction"] = "weather"
        out["refraction_constant_arcsec"] = app.refraction_arcsec
    else:
        out["refraction"] = "none"
        out["refraction_constant_arcsec"] = None
    out["notes"] = [] if app is None else list(app.notes)
    return out


def place_json(frame: str, applied, not_corrected, times, site, weather) -> dict:
    """The head of an ``apparent_place`` block: ``attitude_frame``, ``applied``,
    ``not_corrected``, ``times`` (how many images had one, first, last), ``site``,
    ``weather``; the refraction keys follow (:func:`apparent_place_json`, simulate-sky's
    truth)."""
    return {"attitude_frame": frame, "applied": list(applied),
            "not_corrected": list(not_corrected),
            "times": None if times is None else {"n_images": len(times), "first": min(times),
                                                 "last": max(times), "scale": "utc"},
            "site": None if site is None else site.as_dict(),
            "weather": None if weather is None else weather.as_dict()}


def enu_from_altaz(alt: ArrayLike, az: ArrayLike) -> Array:
    """East-North-Up unit vectors (..., 3) of altitude/azimuth (rad, azimuth N through E)."""
    alt = np.asarray(alt, dtype=float)
    az = np.asarray(az, dtype=float)
    ca = np.cos(alt)
    return np.stack([ca * np.sin(az), ca * np.cos(az), np.sin(alt)], axis=-1)


__all__ = ["ApparentPlaces", "DEFAULT_HUMIDITY", "DEFAULT_TEMPERATURE_C",
           "DEFAULT_WAVELENGTH_UM", "EFFECTS", "Site", "Weather", "apparent_place_json",
           "apparent_places", "effects", "place_json", "frame_to_icrs", "observed_shifted",
           "enu_from_altaz", "standard_pressure_hpa"]
