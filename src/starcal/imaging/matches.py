"""Night-sky calibration straight from images: plate-solve, re-measure, find more stars.

:func:`matches_from_images` is the library function behind ``starcal calibrate-sky --images``:

1. read every image (:mod:`starcal.io.images`) and solve it with astrometry.net's solve-field
   (:mod:`.platesolve`, cached); an image that does not solve is listed and skipped;
2. re-measure the centroid of each star solve-field matched (its ``.corr``) in the image
   (:mod:`.centroids`; ``"auto"`` compares the methods by leave-one-image-out error first);
3. fit the shared intrinsics (the working model) and every attitude, robustly;
4. more stars, ``more_stars`` times: the densest index's catalogue stars of each field projected
   through that fit, matched to detected sources (:mod:`.morestars`), re-measured, checked,
   added, and the model refitted.

It returns the stars as :class:`~starcal.sky.data.SkyMatches` (the caller chooses the final
model and fits, as for any matches) with a record of every image and pass.

Centroid σ: the Gaussian fit's own σ (median 0.03 px per axis on the tetra3 stars) misses most
of the real scatter (0.08 px per axis: atmosphere, PSF shape), and weighting by it alone made
the held-out error worse (0.150 against 0.141 px).  So each star's σ is
``sqrt(σ_fit² + σ_extra²)``, with ``σ_extra`` the per-axis scatter the first fit's residuals
show beyond the mean σ_fit².  Weighting by that was measured no worse than no weights (0.1418
against 0.1413 px at σ_extra = 0.05, 0.1413 at 0.1), and it lets faint stars count for less.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..core.checks import resolve_seed
from ..core.result import CalibrationResult
from ..errors import InputError
from ..io.corr import read_corr_table
from ..io.images import Image, image_stem, is_image_file, read_image
from ..model.cameras import get_camera_model
from . import centroids as C
from . import morestars as MS
from . import platesolve as PS
from ..metrics import rms
from ..sky.data import SkyMatches, radec_to_vector, vector_to_radec
from ..sky.fit import MIN_STARS_PER_IMAGE, fit_sky, leave_one_image_out
from ..sky.views import TWICE, pixel_digest

Array = NDArray[np.float64]
#: The default centroid method: the one with the least leave-one-image-out error on the
#: eight tetra3 images (README table).
DEFAULT_CENTROIDS = "gaussian"
#: Default number of more-star passes: on the tetra3 images the first added 138 stars to 228,
#: a second 1.
DEFAULT_MORE_STARS = 1
#: A catalogue star within this (arcsec) of one already matched in the image is the same star.
SAME_STAR_ARCSEC = 2.0
#: A detection within this (px) of a star already matched is that star.
SAME_SOURCE_PX = 3.0


def image_paths(inputs: Sequence[str | os.PathLike]) -> list[Path]:
    """The images named by ``inputs``: files as given, folders by their image files (sorted).

    A folder's hidden files (names starting with ``.``: the ``._IMG.tiff`` resource forks a Mac
    leaves on a foreign disk, ``.DS_Store``) are not images and are skipped.

    Raises
    ------
    InputError
        A path that does not exist, a folder without image files, an image given twice or two
        images of the same name.
    """
    out: list[Path] = []
    for p in map(Path, inputs):
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.is_file() and is_image_file(q)
                           and not q.name.startswith("."))
            if not found:
                raise InputError(f"{p}: the folder holds no image files (FITS, TIFF, PNG or "
                                 "JPEG)")
            out += found
        elif p.is_file():
            out.append(p)
        elif p.exists():  # a FIFO would hang the reader, a device is no image
            raise InputError(f"{p}: not a regular file (a FIFO, socket or device is no image)")
        else:
            raise InputError(f"{p}: no such file or folder")
    seen: dict[str, Path] = {}
    for p in out:
        if image_stem(p) in seen:
            other = seen[image_stem(p)]
            what = ("the same file given twice" if p.resolve() == other.resolve() else
                    "an image is named by its file name, so rename one of them")
            raise InputError(f"{p} and {other} both name image {image_stem(p)!r}: {what}")
        seen[image_stem(p)] = p
    # The same bytes under two names would be one view counted twice: its held-out error would
    # be an in-sample one, and every stderr too small.
    by_bytes: dict[bytes, Path] = {}
    for p in out:
        try:
            d = PS.file_sha256(p).digest()
        except OSError as e:
            raise InputError(f"{p}: cannot read it ({e.strerror or e})") from None
        if d in by_bytes:
            raise InputError(f"{p} and {by_bytes[d]} hold the same bytes: one image given "
                             "twice would count one view as two (its held-out error in-sample, "
                             "every stderr too small); give each image once")
        by_bytes[d] = p
    return out


def default_cache_dir(first_image: str | os.PathLike | None = None) -> Path:
    """Where solve-field's work files go unless told: ``$XDG_CACHE_HOME/starcal``
    (``~/.cache/starcal``).  Never beside the images: a data folder may be shared or read-only
    (and root may write where it should not).  Entries are keyed by the image's bytes and the
    solver's options, so one cache serves any images."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "starcal"


@dataclass
class ImageRecord:
    """One image: how it was solved and how many of its stars each step kept.

    Attributes
    ----------
    name, path : str
    solve : Solve or None
        None where the image was not read.
    corr_stars : int
        Stars solve-field matched (distinct).
    measured : int
        Of those, the stars whose centroid the method measured (not saturated, fit ok).
    used : bool
        The image's stars go into the calibration.
    note : str
        Why not, where it is not used.
    time_utc : str or None
        The image's time, UTC (:attr:`starcal.io.images.Image.time_utc`).
    time_note : str
        Where it came from, or why there is none (:attr:`starcal.io.images.Image.time_note`).
    """

    name: str
    path: str
    solve: PS.Solve | None
    corr_stars: int = 0
    measured: int = 0
    used: bool = False
    note: str = ""
    #: The full image's pixel of the solved crop's (0, 0) (``--solve-crop``), else (0, 0).
    origin: tuple[int, int] = (0, 0)
    time_utc: str | None = None
    time_note: str = ""


@dataclass(frozen=True)
class PassRecord:
    """One fit of the working model.

    Attributes
    ----------
    number : int
        0 for the solver's stars, then each more-star pass.
    stars : int
        Stars in the fit.
    added : int
        Stars this pass added (0 for pass 0).
    flagged : int
        Stars the robust fit flagged.
    rms_px : float
        Reprojection RMS over the unflagged stars, px.
    counts : dict
        Pass > 0: catalogue stars on the detectors, detections, one-to-one matches, new ones,
        centroid refused, magnitude refused, added (summed over the images).
    """

    number: int
    stars: int
    added: int
    flagged: int
    rms_px: float
    counts: dict = field(default_factory=dict)


@dataclass(frozen=True)
class CentroidChoice:
    """``--centroids auto``: each method's leave-one-image-out RMS on the same stars.

    Attributes
    ----------
    loio_px : dict of str -> float
        Held-out RMS over the stars every method measured and no method's fit flagged, px.
    stars : int
        Those stars.
    chosen : str
    """

    loio_px: dict[str, float]
    stars: int
    chosen: str

    def table(self) -> str:
        lines = [f"{'centroids':<10} {'LOIO px':>8}", "-" * 19]
        for name, v in sorted(self.loio_px.items(), key=lambda kv: kv[1]):
            lines.append(f"{name:<10} {v:8.4f}" + ("  <- chosen" if name == self.chosen else ""))
        return "\n".join(lines)


@dataclass
class ImagesResult:
    """What :func:`matches_from_images` found.

    Attributes
    ----------
    matches : SkyMatches
        Every star of the last pass (images named by their stems; ``sigma`` per star where the
        method gives one; ``time_utc`` where every image used has a time).
    origin : ndarray of int, shape (N,)
        The pass that added each star (0: solve-field's match).
    images : list of ImageRecord
        Every image given, in order.
    resolution : (int, int)
    centroids : str
        The method used.
    choice : CentroidChoice or None
        The comparison, for ``"auto"``.
    passes : list of PassRecord
    fit : CalibrationResult
        The working model's fit of the last pass.
    sigma_extra_px : float
        The per-axis σ added to each fit σ (NaN for methods without σ), px.
    timings : dict of str -> float
        Wall seconds of reading + solving, centroids, fits, more stars.
    """

    matches: SkyMatches
    origin: NDArray[np.int64]
    images: list[ImageRecord]
    resolution: tuple[int, int]
    centroids: str
    choice: CentroidChoice | None
    passes: list[PassRecord]
    fit: CalibrationResult
    sigma_extra_px: float
    timings: dict[str, float]

    @property
    def skipped(self) -> list[ImageRecord]:
        return [r for r in self.images if not r.used]

    def rows(self) -> list[dict[str, Any]]:
        """One record per image given, in order: how it was solved and how many of its stars
        each step kept (the command's image table, the calibration file's ``images``)."""
        m, origin = self.matches, self.origin
        index = {n: k for k, n in enumerate(m.names)}
        out = []
        for r in self.images:
            s, k = r.solve, index.get(r.name)
            mine = (m.image == k) if k is not None else np.zeros(len(m), dtype=bool)
            out.append({"image": r.name, "file": r.path,
                        "solved": bool(s is not None and s.solved),
                        "reason": s.reason if s is not None else r.note,
                        "solve_s": None if s is None else float(s.wall_s),
                        "cached": bool(s is not None and s.cached),
                        "matched": int(r.corr_stars), "measured": int(r.measured),
                        "added": int((mine & (origin > 0)).sum()), "stars": int(mine.sum()),
                        "used": bool(r.used), "note": r.note, "time_utc": r.time_utc,
                        "time_note": r.time_note})
        return out

    def as_json(self) -> dict[str, Any]:
        """What the calibration file records of the images: every image's row (:meth:`rows`,
        the skipped ones with their reason), the centroid method (and ``auto``'s comparison),
        the σ added to each star's, and each pass of the working model."""
        extra = self.sigma_extra_px
        return {"images": self.rows(), "centroids": self.centroids,
                "centroid_choice": None if self.choice is None else {
                    "loio_px": dict(self.choice.loio_px), "stars": self.choice.stars,
                    "chosen": self.choice.chosen},
                "sigma_extra_px": float(extra) if math.isfinite(extra) else None,
                "working_model": list(self.fit.free_names),
                "passes": [{"pass": p.number, "stars": p.stars, "added": p.added,
                            "flagged": p.flagged, "rms_px": p.rms_px, "counts": dict(p.counts)}
                           for p in self.passes]}


@dataclass
class _Stars:
    # One image's stars: positions (px), σ_fit (px), catalogue RA/Dec (deg), magnitude, pass.
    x: Array
    y: Array
    sigma: Array
    ra: Array
    dec: Array
    mag: Array
    origin: NDArray[np.int64]

    def extend(self, other: "_Stars") -> None:
        for f in ("x", "y", "sigma", "ra", "dec", "mag", "origin"):
            setattr(self, f, np.concatenate([getattr(self, f), getattr(other, f)]))

    def __len__(self) -> int:
        return len(self.x)


def matches_from_images(inputs: Sequence[str | os.PathLike], *, fov_deg: float | None = None,
                        cache_dir: str | os.PathLike, centroids: str = DEFAULT_CENTROIDS,
                        more_stars: int = DEFAULT_MORE_STARS,
                        working_model: Sequence[str] = ("f", "u0", "v0", "q1", "q2", "p1", "p2"),
                        method: str = "lm", loss: str = "cauchy", loss_scale: float | None = None,
                        seed: int | None = None, timeout_s: float = PS.TIMEOUT_S,
                        progress: Callable[[int, int], None] | None = None,
                        resolution: tuple[int, int] | None = None,
                        camera_model: str | None = None,
                        solve_crop_px: int | None = None, utc_offset_h: float | None = None,
                        require_times: bool = False) -> ImagesResult:
    """Plate-solve images, re-measure the matched stars, find more; see the module docstring.

    Parameters
    ----------
    inputs : sequence of path-like
        Image files (FITS, TIFF, PNG, JPEG) or folders of them; at least two images.
    fov_deg : float, optional
        Rough horizontal field of view, deg: the solver's scale hint (±15 %) and the fit's
        start; without it solve-field searches 1-60 deg.
    cache_dir : path-like
        Where solve-field's work files are kept (a second run reads them).
    centroids : str
        One of :data:`.centroids.METHODS`, or ``"auto"``.
    more_stars : int
        More-star passes (0: only solve-field's matches).
    working_model : sequence of str
        Free intrinsics of the fits between passes (and of the ``auto`` comparison).
    method, loss, loss_scale, seed
        Of every fit (:func:`~starcal.sky.fit.fit_sky`).
    timeout_s : float
        Wall-clock limit of solve-field per image, s.
    progress : callable (done, total), optional
        Called after each image is solved.
    resolution : (int, int), optional
        The size the images must have (a ``--resolution`` given), checked before solving.
    camera_model : str, optional
        Of every fit (default ``"brown"``); ``working_model`` names its parameters.  A fisheye
        (a model past 90° off the axis) may be calibrated from one image.
    solve_crop_px : int, optional
        Plate-solve the central square of this size only (a fisheye's centre); the more-stars
        passes then grow the matches outward through the fitted model.
    utc_offset_h : float, optional
        The camera clock's offset from UTC, h, for image times that do not say their zone
        (:func:`~starcal.io.images.read_image`).
    require_times : bool
        Refuse, before solving, an image without a time (apparent places from a site need
        every image's).  Otherwise the matches get the images' times only where every image
        used has one.  The passes between solving and the returned matches fit catalogue
        places either way (the caller applies apparent places to the matches).

    Returns
    -------
    ImagesResult

    Raises
    ------
    InputError
        Fewer than two images; a file that is not a readable image; two images of the same
        decoded pixels; images of different sizes; a time that cannot be read, or none with
        ``require_times`` (all checked before anything is solved); astrometry.net or its index
        files missing; fewer than two images solved (each listed with its reason); an unknown
        centroid method.
    """
    if centroids != "auto" and centroids not in C.METHODS:
        raise InputError(f"unknown centroid method {centroids!r}; expected auto or one of "
                         f"{', '.join(C.METHODS)}")
    paths = image_paths(inputs)
    model = get_camera_model(camera_model)
    one_ok = model.max_field_rad > math.pi / 2  # an all-sky frame holds enough stars
    if len(paths) < (1 if one_ok else 2):
        raise InputError(f"{paths[0] if paths else inputs[0]}: one image only; a night-sky "
                         "calibration needs at least two (each has its own attitude, and "
                         "leave-one-image-out needs one to hold out)")
    seed = resolve_seed(seed)
    t0 = time.perf_counter()
    images: list[Image] = []
    records: list[ImageRecord] = []
    scale = PS.scale_hint(fov_deg)
    if solve_crop_px is not None:
        # The crop's own width: a fisheye's centre is near equidistant (angle ∝ radius).
        # Without a field given, at most what it spans where the detector's short side holds
        # a 180° circle (60° for a third of it, past the default search), down to 4.5 times
        # less; a 1-100° search failed on three of the four UMD frames (40 s each), this range
        # solved them (measured: 15-72°, 8 s).
        short = min(read_image(paths[0]).resolution)
        widest = math.degrees(solve_crop_px * math.pi / short)
        scale = (1.15 * widest / 4.5, 1.15 * widest) if fov_deg is None else \
            PS.scale_hint(fov_deg * solve_crop_px / max(read_image(paths[0]).resolution))
    by_pixels: dict[bytes, Path] = {}
    for p in paths:  # every image read and checked before any is solved
        im = read_image(p, utc_offset_h)
        if require_times and im.time_utc is None:
            raise InputError(f"{p}: no usable time of the exposure ("
                             + (im.time_note or "no DATE-OBS, MJD-OBS or EXIF "
                                "DateTimeOriginal") + "); apparent places from --site need "
                             "every image's time: " + _time_fix(im, utc_offset_h))
        if images and im.resolution != images[0].resolution:
            w, h = im.resolution
            w0, h0 = images[0].resolution
            raise InputError(f"{p}: the image is {w}x{h} px but {paths[0]} is {w0}x{h0} px; "
                             "all images must come from one sensor at one size")
        # The same pixels in another format (a TIFF saved as FITS) are one view, as the same
        # bytes are (image_paths).
        d = pixel_digest(im.data)
        if d in by_pixels:
            raise InputError(f"{p} and {by_pixels[d]} hold the same pixels: {TWICE}")
        by_pixels[d] = p
        images.append(im)
    if resolution is not None and tuple(resolution) != images[0].resolution:
        w, h = images[0].resolution
        raise InputError(f"--resolution {resolution[0]}x{resolution[1]}: the images are "
                         f"{w}x{h} px ({paths[0]})")
    solver = PS.find_solver()
    for k, (p, im) in enumerate(zip(paths, images)):
        s = PS.solve_image(solver, im, cache_dir, scale_deg=scale, timeout_s=timeout_s,
                           crop_px=solve_crop_px)
        origin = (0, 0) if solve_crop_px is None else PS.crop_origin(im.resolution,
                                                                     solve_crop_px)
        records.append(ImageRecord(image_stem(p), str(p), s, used=s.solved,
                                   note="" if s.solved else s.reason, origin=origin,
                                   time_utc=im.time_utc, time_note=im.time_note))
        if progress is not None:
            progress(k + 1, len(paths))
    resolution = images[0].resolution
    timings = {"read + solve": time.perf_counter() - t0}
    solved = [k for k, r in enumerate(records) if r.used]
    if len(solved) < (1 if one_ok else 2):
        listing = "; ".join(f"{r.name}: {r.note}" for r in records if not r.used)
        raise InputError(f"only {len(solved)} of {len(paths)} images solved (at least 2 must): "
                         f"{listing}")

    t1 = time.perf_counter()
    corr = {k: _corr_stars(records[k]) for k in solved}
    for k in solved:
        records[k].corr_stars = len(corr[k][0])
    choice = None
    if centroids == "auto" and len(solved) < 2:
        centroids = DEFAULT_CENTROIDS  # the choice holds images out: one image takes the default
    if centroids == "auto":
        choice = _choose_centroids(images, corr, solved, resolution, working_model, fov_deg,
                                   dict(method=method, seed=seed, loss=loss,
                                        loss_scale=loss_scale, camera_model=model.name))
        centroids = choice.chosen
    stars: dict[int, _Stars] = {}
    for k in solved:
        stars[k], measured = _measure_corr(images[k], corr[k], centroids)
        records[k].measured = len(stars[k])
        if len(stars[k]) < MIN_STARS_PER_IMAGE:
            records[k].used = False
            records[k].note = (f"only {len(stars[k])} of its {records[k].corr_stars} matched "
                               f"stars measured (at least {MIN_STARS_PER_IMAGE} needed)"
                               + unmeasured_causes(images[k], measured, centroids))
    used = [k for k in solved if records[k].used]
    if len(used) < (1 if one_ok else 2):
        listing = "; ".join(f"{r.name}: {r.note}" for r in records if not r.used)
        raise InputError(f"only {len(used)} image(s) have enough measured stars: {listing}")
    timings["centroids"] = time.perf_counter() - t1

    opts = dict(method=method, seed=seed, loss=loss, loss_scale=loss_scale,
                camera_model=model.name)
    t2 = time.perf_counter()
    names = [records[k].name for k in used]
    m = _matches(stars, used, names, resolution, None)
    fit = fit_sky(m, resolution, working_model, fov_deg=fov_deg, **opts)
    sigma_extra = _sigma_extra(fit, stars, used)
    if math.isfinite(sigma_extra):  # refit with the weights 1/σ the rest will use
        m = _matches(stars, used, names, resolution, sigma_extra)
        fit = fit_sky(m, resolution, working_model, fov_deg=fov_deg, **opts)
    passes = [PassRecord(0, len(m), 0, int(fit.flagged.sum()), _rms_unflagged(fit))]
    timings["fits"] = time.perf_counter() - t2
    timings["more stars"] = 0.0
    cats: dict[int, tuple[Array, Array, Array]] = {}
    dets: dict[int, MS.Detections] = {}
    subs: dict[int, tuple[Array, float]] = {}
    xyls: dict[int, tuple[Array, Array, Array]] = {}
    for p in range(1, more_stars + 1):
        t3 = time.perf_counter()
        added, counts = 0, {}
        for j, k in enumerate(used):
            if k not in dets:
                subs[k] = C.background_subtracted(images[k])
                dets[k] = MS.detect_sources(images[k], subtracted=subs[k])
                cats[k] = _catalogue(solver, fit, j, resolution, records[k])
                _fill_magnitudes(stars[k], cats[k])
                if centroids == "solver":
                    xyls[k] = PS.read_source_list(records[k].solve.file(".xyls"))
            new, c = _new_stars(images[k], stars[k], fit, j, cats[k], dets[k], resolution,
                                centroids, p, xyls.get(k), subs[k][0])
            stars[k].extend(new)
            added += len(new)
            for key, v in c.items():
                counts[key] = counts.get(key, 0) + v
        timings["more stars"] += time.perf_counter() - t3
        if added == 0:
            passes.append(PassRecord(p, passes[-1].stars, 0, passes[-1].flagged,
                                     passes[-1].rms_px, counts))
            break
        t4 = time.perf_counter()
        m = _matches(stars, used, names, resolution, sigma_extra)
        fit = fit_sky(m, resolution, working_model, fov_deg=fov_deg, **opts)
        timings["fits"] += time.perf_counter() - t4
        passes.append(PassRecord(p, len(m), added, int(fit.flagged.sum()), _rms_unflagged(fit),
                                 counts))
    origin = np.concatenate([stars[k].origin for k in used])
    times = [records[k].time_utc for k in used]
    if all(t is not None for t in times):  # per image, as a matches CSV's time_utc column
        m = replace(m, time_utc=tuple(times))
    return ImagesResult(m, origin, records, resolution, centroids, choice, passes, fit,
                        sigma_extra, timings)


def _time_fix(im: Image, utc_offset_h: float | None) -> str:
    # What to do about an image without a usable time, where a site needs one.
    if "OffsetTimeOriginal" in im.time_note and utc_offset_h is None:
        return "give the camera clock's offset from UTC (--utc-offset HOURS, 2 for UTC+2)"
    return ("give only images that carry their time (FITS DATE-OBS or MJD-OBS, EXIF "
            "DateTimeOriginal), or leave out --site (--refraction fit fits the refraction "
            "without times)")


def _rms_unflagged(fit: CalibrationResult) -> float:
    r = fit.residuals[~fit.flagged]
    return rms(r) if len(r) else math.nan


def _corr_stars(rec: ImageRecord) -> tuple[Array, Array, Array, Array]:
    """x, y (px), RA, Dec (deg) of the distinct stars of an image's ``.corr``: where an index
    star or a source is matched twice, the match of the larger weight is kept."""
    t = read_corr_table(rec.solve.file(".corr"))
    order = np.argsort(-t["match_weight"], kind="stable")
    sky = np.round(np.column_stack([t["ra"], t["dec"]])[order], 9)
    pix = np.round(np.column_stack([t["x"], t["y"]])[order], 3)
    _, a = np.unique(sky, axis=0, return_index=True)
    keep = order[np.sort(a)]
    _, b = np.unique(pix[np.sort(a)], axis=0, return_index=True)
    keep = np.sort(keep[np.sort(b)])
    x0, y0 = rec.origin
    return (t["x"][keep] + x0, t["y"][keep] + y0, np.degrees(t["ra"][keep]),
            np.degrees(t["dec"][keep]))


def _measure_corr(image: Image, corr, method: str) -> tuple[_Stars, C.Centroids]:
    x, y, ra, dec = corr
    c = C.measure(method, image, x, y)
    ok = c.ok
    return _Stars(c.x[ok], c.y[ok], c.sigma[ok], ra[ok], dec[ok], np.full(int(ok.sum()), np.nan),
                  np.zeros(int(ok.sum()), dtype=np.int64)), c


def unmeasured_causes(image: Image, c: C.Centroids, method: str) -> str:
    """Why the stars of ``c`` that are not ``ok`` were not measured, as a clause for the
    image's note (``": 11 have saturated pixels ..."``), with what would keep them; ``""``
    where all were measured."""
    lost = ~c.ok
    if not lost.any():
        return ""
    sat = lost & (c.n_saturated > 0)
    parts = []
    if sat.any():
        source = f", {image.saturation_source}" if image.saturation_source else ""
        parts.append(f"{int(sat.sum())} have saturated pixels (at or above "
                     f"{image.saturation:g}{source}), which method {method} refuses")
    other = int((lost & ~sat).sum())
    if other:
        parts.append(f"{other} could not be fitted (too near the edge, too faint, or the fit "
                     f"moved more than {C.MAX_SHIFT_PX:g} px)")
    fix = ""
    if sat.sum() * 2 >= lost.sum():
        fix = ("; a shorter exposure, or the camera's own frame rather than a stretched "
               "copy, keeps the stars below saturation, or --centroids solver takes "
               "solve-field's centroids, saturated or not")
    return ": " + "; ".join(parts) + fix


def _matches(stars: dict[int, _Stars], used: list[int], names: list[str],
             resolution: tuple[int, int], sigma_extra: float | None) -> SkyMatches:
    # SkyMatches of the used images' stars; σ = sqrt(σ_fit² + σ_extra²) where both are known.
    cat = lambda f: np.concatenate([getattr(stars[k], f) for k in used])  # noqa: E731
    image = np.concatenate([np.full(len(stars[k]), j) for j, k in enumerate(used)])
    sigma = None
    if sigma_extra is not None and math.isfinite(sigma_extra):
        sigma = np.sqrt(cat("sigma") ** 2 + sigma_extra ** 2)
    mag = cat("mag")
    return SkyMatches(image, tuple(names), cat("x"), cat("y"), np.radians(cat("ra")),
                      np.radians(cat("dec")), mag if np.isfinite(mag).all() else None,
                      resolution, f"{len(used)} images", sigma=sigma)


def _sigma_extra(fit: CalibrationResult, stars: dict[int, _Stars], used: list[int]) -> float:
    """Per-axis σ the unflagged residuals show beyond the fits' own σ (NaN without σ), px."""
    s = np.concatenate([stars[k].sigma for k in used])
    if not np.isfinite(s).all():
        return math.nan
    inl = ~fit.flagged
    return float(math.sqrt(max(fit.noise_px ** 2 - float(np.mean(s[inl] ** 2)), 0.0)))


def _catalogue(solver: PS.Solver, fit: CalibrationResult, j: int, resolution: tuple[int, int],
               rec: ImageRecord) -> tuple[Array, Array, Array]:
    # The densest index's stars around image j's fitted boresight, out to the corners.
    # Row 2 of the attitude (sky to camera) is the boresight in the sky frame.
    ra, dec = np.degrees(vector_to_radec(fit.details.attitudes[j][2]))
    radius = MS.field_radius_deg(fit.params["f"], resolution, params=fit.parameters)
    return PS.query_catalogue(solver, float(ra), float(dec), radius,
                              Path(rec.solve.folder) / f"{PS.FIELD}-catalogue.fits")


def _angles_arcsec(ra1, dec1, ra2, dec2) -> tuple[Array, NDArray[np.int64]]:
    # Each star 1's angle to its nearest star 2 (arcsec) and that star's index.
    a = radec_to_vector(np.radians(ra1), np.radians(dec1))
    b = radec_to_vector(np.radians(ra2), np.radians(dec2))
    if len(a) == 0 or len(b) == 0:
        return np.full(len(a), np.inf), np.zeros(len(a), dtype=np.int64)
    cos = a @ b.T
    j = np.argmax(cos, axis=1)
    return np.degrees(np.arccos(np.clip(cos[np.arange(len(a)), j], -1, 1))) * 3600.0, j


def _fill_magnitudes(st: _Stars, cat) -> None:
    # Catalogue magnitudes of the solver's stars (the .corr has none).
    ang, j = _angles_arcsec(st.ra, st.dec, cat[0], cat[1])
    fill = ~np.isfinite(st.mag) & (ang <= SAME_STAR_ARCSEC)
    st.mag[fill] = cat[2][j[fill]]


def _new_stars(image: Image, have: _Stars, fit: CalibrationResult, j: int, cat, det,
               resolution: tuple[int, int], method: str, number: int, xyls, sub) -> tuple[_Stars, dict]:
    """The catalogue stars of image ``j`` newly matched, measured and checked; and counts."""
    ra, dec, mag = cat
    px, py = MS.project(fit.parameters, fit.details.attitudes[j], ra, dec)
    on = np.isfinite(px) & (px >= 0) & (px <= resolution[0] - 1) & (py >= 0) & (py <= resolution[1] - 1)
    cand = MS.match_catalogue(px, py, mag, det, resolution)
    # Not a star already matched: by catalogue position and by detection position.
    ang, _ = _angles_arcsec(ra[cand.cat_index], dec[cand.cat_index], have.ra, have.dec)
    dx, dy = det.x[cand.det_index], det.y[cand.det_index]
    dpix = (np.hypot(dx[:, None] - have.x[None], dy[:, None] - have.y[None]).min(axis=1)
            if len(have) and len(cand) else np.full(len(cand), np.inf))
    new = (ang > SAME_STAR_ARCSEC) & (dpix > SAME_SOURCE_PX)
    if method == "solver":  # the solver's own centroid: its nearest source within 1 px
        c = _nearest_source(xyls, dx, dy)
    else:
        c = C.measure(method, image, dx, dy)
    # Within max(0.5 px, 5 robust σ) (2-D, from the per-axis σ) of the prediction.
    tol = max(0.5, 5.0 * fit.robust_sigma_px * math.sqrt(2.0))
    near = c.ok & (np.hypot(c.x - cand.pred_x, c.y - cand.pred_y) <= tol)
    good = new & near
    bad_mag = np.zeros(len(cand), dtype=bool)
    if good.any():
        bad_mag[good] = MS.magnitude_outliers(det.flux[cand.det_index][good],
                                              mag[cand.cat_index][good])
    keep = good & ~bad_mag
    ci = cand.cat_index[keep]
    n = int(keep.sum())
    counts = {"catalogue on detector": int(on.sum()), "detections": len(det),
              "matched one to one": len(cand), "new": int(new.sum()),
              "centroid refused": int((new & ~near).sum()), "magnitude refused": int(bad_mag.sum()),
              "added": n}
    return _Stars(c.x[keep], c.y[keep], c.sigma[keep], ra[ci], dec[ci], mag[ci],
                  np.full(n, number, dtype=np.int64)), counts


def _nearest_source(xyls, x: Array, y: Array, max_px: float = 1.0) -> C.Centroids:
    sx, sy, _ = xyls
    out = C.Centroids.empty(len(x))
    if len(sx) == 0 or len(x) == 0:
        return out
    from scipy.spatial import cKDTree

    d, i = cKDTree(np.column_stack([sx, sy])).query(np.column_stack([x, y]))
    ok = d <= max_px
    out.x[ok], out.y[ok] = sx[i[ok]], sy[i[ok]]
    out.ok[ok] = True
    return out


def _choose_centroids(images, corr, solved, resolution, working_model, fov_deg, opts
                      ) -> CentroidChoice:
    """Each method's held-out error on the stars every method measured and no fit flagged."""
    meas = {name: {k: C.measure(name, images[k], corr[k][0], corr[k][1]) for k in solved}
            for name in C.METHODS}
    common = {k: np.logical_and.reduce([meas[name][k].ok for name in C.METHODS]) for k in solved}
    used = [k for k in solved if common[k].sum() >= MIN_STARS_PER_IMAGE]
    if len(used) < 2:
        raise InputError("--centroids auto: fewer than two images have stars that every "
                         "method measured; choose a method with --centroids")
    sets = {}
    for name in C.METHODS:
        st = {k: _Stars(meas[name][k].x[common[k]], meas[name][k].y[common[k]],
                        meas[name][k].sigma[common[k]], corr[k][2][common[k]],
                        corr[k][3][common[k]], np.full(int(common[k].sum()), np.nan),
                        np.zeros(int(common[k].sum()), np.int64)) for k in used}
        sets[name] = _matches(st, used, [str(k) for k in used], resolution, None)
    fits = {name: fit_sky(m, resolution, working_model, fov_deg=fov_deg, **opts)
            for name, m in sets.items()}
    inliers = ~np.logical_or.reduce([f.flagged for f in fits.values()])
    loio = {}
    for name, m in sets.items():
        from ..sky.init import initialise

        start = initialise(m, resolution, fov_deg, seed=opts["seed"])
        cv = leave_one_image_out(m, resolution, working_model, start, inliers=inliers, **opts)
        loio[name] = cv.rms_inliers_px
    chosen = min(loio, key=lambda n: (loio[n], C.METHODS.index(n)))
    return CentroidChoice(loio, int(inliers.sum()), chosen)


__all__ = ["CentroidChoice", "DEFAULT_CENTROIDS", "default_cache_dir", "DEFAULT_MORE_STARS", "ImageRecord",
           "ImagesResult", "PassRecord", "image_paths", "matches_from_images"]
