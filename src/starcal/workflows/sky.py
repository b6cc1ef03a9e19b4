"""The ``calibrate-sky`` command's work: from star matches (of files or of images) to one
calibration, with the data checked once, one start per camera model, the model selection, the
held-out error, the refraction comparison and the pointing map, computed once."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np


from ..core.checks import require_type, resolve_seed
from ..core.robust import check_loss_scale
from ..errors import InputError
from ..model.cameras import CAMERA_MODELS
from ..sky.data import SkyMatches
from ..sky.fit import (check_sky_data, cross_validate_images, find_refraction, fit_sky,
                       model_free, splits_stars)
from ..sky.clock import judge_clock
from ..sky.init import initialise
from ..sky.select import select_camera_model, select_model
from ..sky.views import check_distinct_views
from ..sky.weather import judge_weather
from ..solvers import get_method
from .outcome import CalibrationOutcome


@dataclass(frozen=True)
class RefractionCheck:
    """A fitted refraction beside the same camera model fitted without it.

    Attributes
    ----------
    plain : CalibrationResult
        The fit without refraction.
    plain_cv : CrossValidation or None
        Its held-out error over the same stars.
    """

    plain: Any
    plain_cv: Any = None


@dataclass(frozen=True)
class SkyOutcome(CalibrationOutcome):
    """:class:`CalibrationOutcome` of the night sky, with what its console shows besides.

    Attributes
    ----------
    matches : SkyMatches
        The matches fitted: apparent places applied where the times and the site allow.
    start : SkyStart
        The chosen camera model's start.
    apparent : ApparentPlaces or None
        What was applied to the catalogue places (``matches.apparent``).
    refraction : str or None
        ``"fit"`` where the refraction was fitted with the intrinsics.
    camera_model_table : str or None
        One line per camera model (``camera_model="auto"``).
    refraction_check : RefractionCheck or None
        With ``refraction="fit"``.
    """

    matches: Any = None
    start: Any = None
    apparent: Any = None
    refraction: str | None = None
    camera_model_table: str | None = None
    refraction_check: RefractionCheck | None = None


#: The note where the matches have times but no site was given (and no fitted refraction).
TIMES_WITHOUT_SITE = (
    "refraction not corrected: the images have times (time_utc) but no --site was given, so "
    "only the geocentric apparent places (annual aberration, light deflection) were applied; "
    "images taken from the ground then give a biased f (30 simulated ground images at 25-70 "
    "deg altitude: f 2.3 px = 13 stderr short); give --site LAT,LON[,HEIGHT_M] for refraction "
    "from the weather, or --refraction fit")


def noted_places(matches: SkyMatches, refraction: str | None = None) -> SkyMatches:
    """``matches`` with :data:`TIMES_WITHOUT_SITE` among their apparent places' notes where
    they had times but no site (the annual aberration applied, refraction not, which from
    the ground biases f as much as no correction at all; the JSON says so too)."""
    app = matches.apparent
    if app is not None and app.frame == "gcrs" and refraction != "fit":
        return matches.with_apparent(dataclasses.replace(
            app, notes=app.notes + (TIMES_WITHOUT_SITE,)))
    return matches


def check_options(camera_model: str | None = "brown", terms: str = "auto", *,
                  method: str = "lm", loss: str = "linear", loss_scale: float | None = None,
                  refraction: str | None = None, site: Any = None) -> list[str]:
    """Refuse options no sky fit can take, before any work (a command calls it before it
    solves images); return the camera models to compare.

    Returns
    -------
    list of str
        Every registered model for ``camera_model="auto"``, else the one named.

    Raises
    ------
    InputError
        An unknown camera model; ``terms`` not a choice of each model; a ``loss_scale``
        without a robust loss; a robust loss with a method that does not end in LM; a
        method that does not take a model; ``refraction`` other than "fit"; a fitted
        refraction with a site (the weather gives it).
    """
    models = list(CAMERA_MODELS) if camera_model == "auto" else [camera_model or "brown"]
    unknown = [m for m in models if m not in CAMERA_MODELS]
    if unknown:
        raise InputError(f"--camera-model {unknown[0]}: expected auto or one of "
                         + ", ".join(CAMERA_MODELS))
    if terms != "auto":
        lacking = [m for m in models if terms not in CAMERA_MODELS[m].candidates]
        if lacking:
            raise InputError(f"--model {terms} is not a choice of the {lacking[0]} camera "
                             "model; its choices are "
                             + ", ".join(CAMERA_MODELS[lacking[0]].candidates))
    check_loss_scale(loss, loss_scale)
    if loss != "linear" and not get_method(method).takes_robust_loss:
        raise InputError(f"--method {method} cannot take the {loss} loss (only methods that "
                         "end in LM do); add --loss linear")
    for m in models:
        if not CAMERA_MODELS[m].accepts_method(method):
            raise InputError(f"--method {method} does not take the {m} camera model; it "
                             f"takes {', '.join(CAMERA_MODELS[m].methods)}")
    if refraction is not None and refraction != "fit":
        raise InputError(f"refraction {refraction!r}: expected 'fit' or none")
    if site is not None and refraction == "fit":
        raise InputError("--refraction fit is for data without times or site; with --site "
                         "(and the images' times) refraction comes from the weather")
    return models


def calibrate_sky(matches: SkyMatches, resolution: tuple[int, int] | None = None, *,
                  camera_model: str | None = "brown", terms: str = "auto",
                  fov_deg: float | None = None, site: Any = None, weather: Any = None,
                  refraction: str | None = None, method: str = "lm", seed: int | None = None,
                  loss: str = "linear", loss_scale: float | None = None,
                  images: Any = None, correction: Any = None) -> SkyOutcome:
    """Calibrate from night-sky matches, with everything the faces show.

    Parameters
    ----------
    matches : SkyMatches
        In the catalogue's frame (ICRS); the apparent places are applied here.
    resolution : (int, int), optional
        Detector (width, height), px; default the matches' own.
    camera_model : str
        A registered camera model, or ``"auto"``: each model's own selection, then the model
        of the least held-out error.
    terms : str
        The distortion terms (a candidate name of the model: ``"q1"``, ``"k1k2"``), or
        ``"auto"``: chosen by the held-out error.
    fov_deg : float, optional
        Rough horizontal field of view, deg, for the start.
    site, weather : Site, Weather, optional
        Apparent places where the matches have times (:func:`starcal.sky.apparent.
        apparent_places`).
    refraction : "fit", optional
        Fit the refraction constant and zenith with the intrinsics.
    method, seed, loss, loss_scale
        As for :func:`starcal.sky.fit.fit_sky`; the seed is drawn once where None.
    images : ImagesResult, optional
        How the matches were found (``calibrate-sky --images``), kept in the outcome.
    correction : str or CorrectionSpec, optional
        ``--correction`` (:func:`starcal.sky.correction.correct_sky`); the fit is then the
        camera refitted with the chosen correction on (``cv`` stays the camera's own).

    Returns
    -------
    SkyOutcome

    Raises
    ------
    InputError
        What :func:`check_options` refuses; matches no fit can use
        (:func:`~starcal.sky.fit.check_sky_data`, checked once for the richest candidate);
        one view under two names; no image size.
    """
    from ..sky.apparent import apparent_places

    require_type(matches, SkyMatches, "calibrate_sky(matches)")
    models = check_options(camera_model, terms, method=method, loss=loss,
                           loss_scale=loss_scale, refraction=refraction, site=site)
    if resolution is None:
        if matches.resolution_px is None:
            raise InputError(f"{matches.source}: the file gives no image size; pass "
                             "--resolution WxH")
        resolution = matches.resolution_px
    # Checked once, for the richest candidate of every model compared.
    n_intr = max(len(model_free(d, camera_model=m)) for m in models
                 for name, d in CAMERA_MODELS[m].candidates.items()
                 if terms in ("auto", name))
    check_sky_data(matches, resolution, n_intr)
    check_distinct_views(matches, resolution)  # in the catalogue's frame, before apparent places
    # The images' times are read from their files: a clock on local time is the usual slip.
    hint = ("image times not in UTC? (a camera clock on local time: --utc-offset HOURS; the "
            "times and their sources are listed above)" if images is not None else
            "times not in UTC?")
    matches = noted_places(apparent_places(matches, site, weather, times_hint=hint), refraction)
    seed = resolve_seed(seed)
    # Every fit below takes the data as checked above (check_data=False); the held-out fits
    # of cross-validation never check.
    opts = dict(method=method, seed=seed, loss=loss, loss_scale=loss_scale)
    selection = table = plain = None
    if len(models) > 1:
        starts = {m: initialise(matches, resolution, fov_deg, seed=seed, camera_model=m)
                  for m in models}
        cands = None if terms == "auto" else {terms: None}
        selection, table = select_camera_model(matches, resolution, starts, cands,
                                               refraction=refraction, check_data=False,
                                               **opts)
        fit, cv = selection.best.fit, selection.best.cv
        start = starts[fit.parameters.camera_model]
    else:
        model = models[0]
        start = initialise(matches, resolution, fov_deg, seed=seed, camera_model=model)
        if terms == "auto":
            selection = select_model(matches, resolution, start=start, refraction=refraction,
                                     camera_model=model, check_data=False, **opts)
            fit, cv = selection.best.fit, selection.best.cv
        else:
            free = model_free(CAMERA_MODELS[model].candidates[terms], camera_model=model)
            zenith = refraction
            if refraction == "fit":
                # The fit without refraction starts the zenith search and is the comparison
                # below: one solve for both.
                plain = fit_sky(matches, resolution, free, start=start, camera_model=model,
                                check_data=False, **opts)
                zenith = find_refraction(matches, resolution, free, start, plain=plain,
                                         camera_model=model, **opts)
            fit = fit_sky(matches, resolution, free, start=start, refraction=zenith,
                          camera_model=model, check_data=False, **opts)
    # Times not in UTC (with a site) show as refraction the clock moved: name that cause.
    fit = judge_clock(fit)
    # A wrong height (the default pressure is its standard atmosphere's) or weather: warn.
    fit = judge_weather(fit, resolution)
    if selection is None:
        # Held-out errors over the stars a robust fit does not flag (all, for least squares).
        model = fit.parameters.camera_model
        inl = ~fit.flagged if fit.loss != "linear" else None
        ref = None if fit.details.refraction is None else fit.details.refraction.as_start()
        cv = (cross_validate_images(matches, resolution, free, start, inliers=inl,
                                    refraction=ref, camera_model=model, warm=fit, **opts)
              if matches.n_images >= 2 or splits_stars(1, model) else None)
    check = None
    if refraction == "fit":
        check = _without_refraction(matches, resolution, fit, cv, start, opts, plain)
    chosen = None
    if isinstance(correction, str):
        from ..core.correction_spec import parse_correction

        correction = parse_correction(correction)
    if correction is not None and correction.kind != "none":
        from ..sky.correction import correct_sky

        chosen = correct_sky(matches, fit, correction, resolution)
        fit = chosen.result
    return SkyOutcome(fit, cv, selection, images=images, matches=matches, start=start,
                      apparent=matches.apparent, refraction=refraction,
                      camera_model_table=table, refraction_check=check, correction=chosen)


def _without_refraction(matches, resolution, fit, cv, start, opts, plain=None
                        ) -> RefractionCheck:
    # The same camera model and terms, no refraction, held out over the same stars (``plain``:
    # that fit where it was made already).
    model = fit.parameters.camera_model
    terms = CAMERA_MODELS[model].names
    free = tuple(n for n in fit.free_names if n in terms)
    if plain is None or tuple(plain.free_names) != free:
        plain = fit_sky(matches, resolution, free, start=start, camera_model=model,
                        check_data=False, **opts)
    plain_cv = (cross_validate_images(matches, resolution, free, start,
                                      inliers=cv.inliers, camera_model=model, warm=plain,
                                      **opts)
                if cv is not None else None)
    return RefractionCheck(plain, plain_cv)




def calibrate_sky_sessions(sessions, resolution: tuple[int, int] | None = None, *,
                           camera_model: str | None = "brown", terms: str = "full",
                           thermal=None, choose=(), fov_deg: float | None = None,
                           site: Any = None, weather: Any = None, method: str = "lm",
                           seed: int | None = None, loss: str = "linear",
                           loss_scale: float | None = None) -> SkyOutcome:
    """Calibrate one camera from several nights (:mod:`starcal.sessions.sky_fit`), each
    night's apparent places from its own times where a site is given.

    Parameters
    ----------
    sessions : sequence of SkySession
        In the catalogue's frame.
    terms : str
        The camera model's distortion terms (a candidate name; ``"auto"`` is not taken:
        sessions fit the terms named, default the model's full set).
    thermal : mapping of str -> int, optional
        Intrinsics polynomial in temperature.
    choose : sequence of str, optional
        Intrinsics whose declaration (shared or linear in temperature) the held-out nights
        choose (:func:`starcal.sessions.sky_fit.select_sky_declarations`); the table goes
        into ``result.details.sessions.declarations``.
    camera_model, fov_deg, site, weather, method, seed, loss, loss_scale
        As for :func:`calibrate_sky`.

    Returns
    -------
    SkyOutcome
        Each night's held-out RMS (predicted from the others: only its attitudes fitted) in
        ``result.details.sessions.held_out_rms_px``, from two nights on.
    """
    from ..sessions.sky_fit import calibrate_sky_sessions as fit_sessions
    from ..sessions.sky_problem import SkySession
    from ..sky.apparent import apparent_places

    if camera_model == "auto" or terms == "auto":
        raise InputError("sessions of the sky take one --camera-model and --model terms (auto "
                         "is not chosen across sessions yet); name them, e.g. --model full")
    models = check_options(camera_model, terms, method=method, loss=loss,
                           loss_scale=loss_scale, site=site)
    sessions = tuple(sessions)
    if resolution is None:
        sizes = {s.matches.resolution_px for s in sessions}
        if None in sizes or len(sizes) != 1:
            raise InputError("the sessions' files give no one image size; pass --resolution WxH")
        resolution = sizes.pop()
    free = model_free(CAMERA_MODELS[models[0]].candidates[terms], camera_model=models[0])
    for s in sessions:
        check_distinct_views(s.matches, resolution)
    placed = tuple(SkySession(s.name, noted_places(apparent_places(s.matches, site, weather)),
                              s.temperature_c) for s in sessions)
    seed = resolve_seed(seed)
    declarations = ()
    if choose:
        from ..sessions.sky_fit import select_sky_declarations

        sel = select_sky_declarations(placed, resolution, choose, free, thermal=thermal,
                                      fov_deg=fov_deg, method=method, seed=seed,
                                      camera_model=models[0])
        thermal, declarations = sel.thermal, sel.rows()
    fit = fit_sessions(placed, resolution, free, thermal=thermal, fov_deg=fov_deg,
                       method=method, seed=seed, loss=loss, loss_scale=loss_scale,
                       camera_model=models[0])
    held = None
    if len(placed) >= 2 and fit.converged:
        from ..sessions.sky_fit import sky_held_out_errors

        e2 = sky_held_out_errors(placed, fit, resolution, free, fov_deg=fov_deg,
                                 method=method, seed=fit.seed, camera_model=models[0])
        n = np.cumsum([0] + [len(s.matches) for s in placed])
        held = np.array([np.sqrt(np.mean(e2[n[j]:n[j + 1]])) for j in range(len(placed))])
    values = {}
    if thermal:
        # Each night alone, for the report's figure of each thermal intrinsic against T.
        from ..sessions.details import each_alone

        values = each_alone(lambda s: fit_sky(s.matches, resolution, free, fov_deg=fov_deg,
                                              method=method, seed=fit.seed, loss=loss,
                                              camera_model=models[0]),
                            placed, thermal)
    d = fit.details
    fit = dataclasses.replace(fit, details=dataclasses.replace(
        d, sessions=dataclasses.replace(d.sessions, declarations=declarations,
                                        held_out_rms_px=held, session_values=values)))
    return SkyOutcome(fit, None, None, matches=fit.data, apparent=placed[0].matches.apparent)


__all__ = ["RefractionCheck", "SkyOutcome", "TIMES_WITHOUT_SITE", "calibrate_sky",
           "calibrate_sky_sessions", "check_options"]
