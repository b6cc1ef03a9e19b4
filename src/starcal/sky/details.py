"""The night sky's own part of a calibration result, and how it shows itself.

:class:`SkyDetails` holds what only a night-sky fit has (one attitude per image, the images'
figures, what was applied to the catalogue places) and implements
:class:`starcal.core.details.Details`: the calibration JSON's ``attitudes``,
``attitude_convention`` and ``apparent_place`` blocks, the summary's "in 8 images", and the
report's "Images" table and per-image residual maps all come from here, so the writers above
never name the sky.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..core.details import Figure, Section
from .data import vector_to_radec
from .refraction import Refraction

Array = NDArray[np.float64]

#: How results name each reference frame of the attitudes.
FRAMES = {
    "icrs": "ICRS (catalogue J2000 directions; no aberration or refraction applied)",
    "gcrs": "GCRS (geocentric apparent directions: annual aberration and light deflection "
            "applied, J2000 axes)",
    "enu": "observed East-North-Up at each image's time and site (precession-nutation, "
           "annual and diurnal aberration, refraction applied)",
}
#: Above this many images the report's image table lists the :data:`REPORT_WORST` of largest RMS.
REPORT_MAX_IMAGES = 200
REPORT_WORST = 50


def attitude_key(frame: str) -> str:
    """The calibration file's key of an attitude mapping ``frame`` to the sensor."""
    return "R_sky_to_sensor" if frame == "icrs" else "R_frame_to_sensor"


@dataclass(frozen=True)
class SkyDetails:
    """The night sky's own part of a :class:`~starcal.core.result.CalibrationResult`.

    Attributes
    ----------
    image_names : tuple of str, shape (K,)
    stars_per_image : ndarray of int, shape (K,)
    attitudes : ndarray, shape (K, 3, 3)
        Rotations reference frame -> sensor of each image: ``V_sensor = R @ s``, sensor x
        along columns, y along rows, z the optical axis; ``s`` in :attr:`frame`.
    attitude_stderr_arcsec : ndarray, shape (K, 3)
        Standard errors of the three small rotations about the sensor axes, arcsec.
    image_rms_px, image_rms_arcsec : ndarray, shape (K,)
        Reprojection RMS of each image, px, and the RMS angle of its stars, arcsec.
    frame : str
        The attitudes' reference frame: a key of :data:`FRAMES` (``"icrs"``, ``"gcrs"``,
        ``"enu"``).
    boresight_radec : ndarray, shape (K, 2), or None
        ICRS right ascension and declination (rad) of each optical axis where the frame is not
        ICRS (computed back through the apparent places) or a fitted refraction displaced the
        stars (taken back through it); None: from the attitudes.
    boresight_altaz : ndarray, shape (K, 2), or None
        Observed altitude and azimuth (rad, azimuth from North through East) of each optical
        axis, in the ``"enu"`` frame.
    apparent : ApparentPlaces or None
        What was applied to the catalogue positions (:mod:`.apparent`); None: nothing.
    refraction : Refraction or None
        The fitted refraction (``--refraction fit``), held: what predicts other images.
    """

    image_names: tuple[str, ...]
    stars_per_image: np.ndarray
    attitudes: Array
    attitude_stderr_arcsec: Array
    image_rms_px: Array
    image_rms_arcsec: Array
    frame: str = "icrs"
    boresight_radec: Array | None = None
    boresight_altaz: Array | None = None
    apparent: Any = None
    refraction: Refraction | None = None

    def boresights(self) -> tuple[Array, Array]:
        """ICRS RA and Dec (rad) of each image's optical axis (the sensor's +z), shape (K,) each."""
        if self.boresight_radec is not None:
            return self.boresight_radec[:, 0], self.boresight_radec[:, 1]
        return vector_to_radec(self.attitudes[:, 2, :])

    # -- starcal.core.details.Details -------------------------------------------------------
    def where(self) -> str:
        """``"in K images"``: where the stars are."""
        return f"in {len(self.image_names)} images"

    def parameter_breakdown(self, result) -> str:
        """``"7 intrinsic + 8 attitude"`` (with the refraction's where fitted)."""
        n_cam = result.parameters.n_free
        extra = len(result.free_names) - n_cam
        return (f"{n_cam} intrinsic + " + (f"{extra} refraction + " if extra else "")
                + f"{result.n_free - len(result.free_names)} attitude")

    def residual_title(self) -> str:
        """The residual map of every star is of all images."""
        return ", all images"

    def _held_out(self, result, cv) -> Array | None:
        # Every scheme by images holds each image out once: its held-out RMS is per image.
        return None if cv is None else cv.rms_by(result.data.image, len(self.image_names))

    def json_entries(self, result, cv) -> tuple[dict[str, Any], dict[str, Any]]:
        """The ``fit`` entries (``model``, ``n_images``) and the top-level blocks:
        ``attitudes`` (one per image with its time, boresight, stderr, RMS and held-out RMS),
        ``attitude_convention`` and ``apparent_place`` (:func:`.apparent.apparent_place_json`),
        and the units' note (f in px)."""
        from .apparent import apparent_place_json

        fit = {"model": list(result.parameters.free_names) + [
                   n for n in result.free_names if n not in result.parameters.free_names
                   and "_dT" not in n], "n_images": len(self.image_names)}
        ra, dec = self.boresights()
        loio = self._held_out(result, cv)
        key = attitude_key(self.frame)
        times = result.data.time_utc
        attitudes = [
            {"image": name, **({} if times is None else {"time_utc": times[k]}),
             "n_stars": int(self.stars_per_image[k]),
             key: self.attitudes[k].tolist(),
             "boresight_ra_deg": math.degrees(ra[k]), "boresight_dec_deg": math.degrees(dec[k]),
             "stderr_arcsec": self.attitude_stderr_arcsec[k],
             "rms_px": float(self.image_rms_px[k]), "rms_arcsec": float(self.image_rms_arcsec[k]),
             "held_out_rms_px": None if loio is None else float(loio[k])}
            for k, name in enumerate(self.image_names)]
        s_of = "s_J2000" if self.frame == "icrs" else "s"
        if "refraction" in result.params:
            # The fitted refraction acts on the star directions before the attitude.
            s_of = (f"refract({s_of}), refract moving each star towards apparent_place.zenith "
                    "by atan(R tan z) (apparent_place.model; R = "
                    "apparent_place.refraction_constant_arcsec)")
        convention = (
            f"V_sensor = R_sky_to_sensor @ {s_of}" if self.frame == "icrs" else
            f"V_sensor = R_frame_to_sensor @ {s_of}, s in {FRAMES[self.frame]}") + (
            "; sensor x along columns, y along rows, z the optical axis")
        top = {"units_note": "pixel units: the pixel size is unknown, so pixel_size_mm is "
                             "[1, 1] and f is in px",
               "attitudes": attitudes, "attitude_convention": convention,
               "apparent_place": apparent_place_json(result)}
        return fit, top

    def _apparent_section(self, result) -> Section:
        # "Apparent places": everything the JSON's apparent_place block says about how the
        # catalogue places were corrected, as a table (the report states what the file does).
        from .apparent import apparent_place_json

        ap = apparent_place_json(result)
        applied = ", ".join(ap["applied"]) or "nothing"
        missing = ", ".join(ap["not_corrected"]) or "nothing"
        rows: list[tuple[str, str]] = [
            ("corrected", applied), ("not corrected", missing),
            ("attitude frame", f"{ap['attitude_frame']}: {FRAMES.get(ap['attitude_frame'], '')}")]
        t = ap["times"]
        rows.append(("times (UTC)", "none given" if t is None else
                     f"{t['n_images']} images, {t['first']}"
                     + (f" to {t['last']}" if t["last"] != t["first"] else "")))
        site = ap["site"]
        rows.append(("site", "none given" if site is None else
                     f"latitude {site['lat_deg']:g}°, longitude {site['lon_deg']:g}°, "
                     f"height {site['height_m']:g} m"))
        wx = ap["weather"]
        rows.append(("weather", "none used" if wx is None else
                     f"{wx['pressure_hpa']:g} hPa, {wx['temperature_c']:g} °C, relative "
                     f"humidity {wx['relative_humidity']:g}, wavelength "
                     f"{wx['wavelength_um']:g} µm"))
        r = ap["refraction_constant_arcsec"]
        refr = {"none": "not corrected", "weather": "from the weather (ERFA)",
                "fit": "fitted"}[ap["refraction"]]
        if r is not None:
            se = ap.get("refraction_constant_stderr_arcsec")
            refr += f"; constant {r:.4g} arcsec" + (
                f" ± {se:.2g}" if se is not None and math.isfinite(se) else "")
        rows.append(("refraction", refr))
        for z in ap.get("zenith") or ():
            rows.append((f"fitted zenith {z['group']}",
                         f"RA {z['ra_deg']:.4f}°, Dec {z['dec_deg']:.4f}°"))
        paragraphs = ("What was applied to the catalogue places before the fit (the "
                      "calibration file's apparent_place block).",) + tuple(
                          f"Note: {n}" for n in ap["notes"])
        return Section("Apparent places", paragraphs, ("", "value"), tuple(rows),
                       table_id="apparent-place")

    def report_sections(self, result, cv) -> list[Section]:
        """"Apparent places": what was corrected (refraction, aberration), the site, the
        weather and the times, as the JSON's ``apparent_place``;
        "Images": a table of each image (the :data:`REPORT_WORST` of largest RMS beyond
        :data:`REPORT_MAX_IMAGES` images), and the residual map of each image."""
        data = result.data
        k_all = len(self.image_names)
        ra, dec = self.boresights()
        loio = self._held_out(result, cv)
        flags = np.bincount(data.image[result.flagged], minlength=k_all)
        shown = np.arange(k_all)
        paragraphs: tuple[str, ...] = ()
        if k_all > REPORT_MAX_IMAGES:
            # Thousands of rows help nobody: the images most worth a look, the rest in the JSON.
            shown = np.argsort(-np.nan_to_num(self.image_rms_px, nan=np.inf),
                               kind="stable")[:REPORT_WORST]
            paragraphs = (f"{k_all} images; the {REPORT_WORST} of largest RMS are listed "
                          f"(median RMS {np.nanmedian(self.image_rms_px):.4f} px; the "
                          "calibration JSON lists every image).",)

        def fmt(v: float) -> str:
            return "—" if not math.isfinite(v) else f"{v:.4f}"

        rows = tuple(
            (self.image_names[k], str(int(self.stars_per_image[k])), str(int(flags[k])),
             f"{self.image_rms_px[k]:.4f}", f"{self.image_rms_arcsec[k]:.2f}",
             "—" if loio is None else fmt(float(loio[k])),
             f"{math.degrees(ra[k]):.4f}", f"{math.degrees(dec[k]):.4f}")
            for k in shown)
        maps = Figure("residual_maps",
                      {"xy": data.xy, "residuals": result.residuals, "groups": data.image,
                       "names": list(self.image_names),
                       "resolution": result.sensor.resolution_px, "flagged": result.flagged},
                      element_id="image-residual-maps", alt="residual map of each image")
        return [self._apparent_section(result), Section("Images", paragraphs,
                        ("image", "stars", "flagged", "RMS px", "RMS arcsec", "held-out px",
                         "boresight RA deg", "Dec deg"), rows, table_id="images"),
                Section("Residuals of each image", figures=(maps,))]


__all__ = ["FRAMES", "REPORT_MAX_IMAGES", "REPORT_WORST", "SkyDetails", "attitude_key"]
