"""The ``calibrate`` command's work: a turntable calibration with its checks, held-out error,
statistical floor and pointing map, computed once."""

from __future__ import annotations

from collections.abc import Sequence

from ..core.checks import require_type
from ..core.robust import check_loss_scale
from ..errors import InputError
from ..lab.data import LabData
from ..lab.fit import calibrate, stated_noise
from ..metrics import statistical_floor
from ..model.parameters import Parameters
from ..model.sensor import Sensor
from ..solvers import get_method
from ..solvers.lm import LOOSE_FTOL
from .outcome import CalibrationOutcome, NoiseFloor


def calibrate_lab(data: LabData, method: str = "lm", *, sensor: Sensor | None = None,
                  parameters: Parameters | None = None, free: Sequence[str] | None = None,
                  seed: int | None = None, ftol: float | None = None, loss: str = "linear",
                  loss_scale: float | None = None, noise_px: float | None = None,
                  cv_folds: int | None = None, correction=None) -> CalibrationOutcome:
    """Calibrate from turntable data, with everything the faces show.

    Parameters
    ----------
    data : LabData
    method : str
        A key of :data:`starcal.solvers.METHODS`.
    sensor, parameters, free, seed, loss, loss_scale, noise_px
        As for :func:`starcal.lab.fit.calibrate`.
    ftol : float, optional
        LM's stopping rule, given where the method's record says its LM takes it; looser than
        :data:`~starcal.solvers.lm.LOOSE_FTOL` adds a warning.
    cv_folds : int, optional
        K of a K-fold cross-validation (2 to the number of positions), of the camera model
        alone (the correction has its own, ``outcome.correction.selection``).
    correction : str or CorrectionSpec, optional
        ``--correction``: none (default), auto, spline[:NxM], s-curve, spline[:NxM]+s-curve
        (:func:`starcal.lab.correction.correct_lab`); ``result`` is then the camera refitted
        with the chosen correction on.

    Returns
    -------
    CalibrationOutcome
        With ``floor`` where ``noise_px`` is given.

    Raises
    ------
    InputError
        A robust ``loss_scale`` with the linear loss; ``cv_folds`` out of range; what
        :func:`~starcal.lab.fit.calibrate` refuses.
    """
    require_type(data, LabData, "calibrate_lab(data)")
    check_loss_scale(loss, loss_scale)
    if cv_folds is not None and not 2 <= cv_folds <= len(data):
        raise InputError(f"--cv {cv_folds}: K must be from 2 to {len(data)} (the number of "
                         "positions)")
    options = get_method(method).with_lm_options({}, {"ftol": ftol} if ftol is not None else {})
    res = calibrate(data, method, sensor=sensor, parameters=parameters, free=free, seed=seed,
                    options=options, loss=loss, loss_scale=loss_scale, noise_px=noise_px)
    cv = lab_correction = None
    if cv_folds is not None:
        from ..lab.validation import cross_validate

        cv = cross_validate(data, cv_folds, method, seed=res.seed, full=res, sensor=sensor,
                            parameters=parameters, free=free, options=options, loss=loss,
                            loss_scale=res.loss_scale)
    if correction is not None:
        from ..core.correction import CorrectionSpec, parse_correction

        spec = correction if isinstance(correction, CorrectionSpec) else parse_correction(
            correction)
        if spec.kind != "none":
            from ..lab.correction import correct_lab

            lab_correction = correct_lab(data, res, spec)
            res = lab_correction.result
    return CalibrationOutcome(res, cv, floor=noise_floor(data, res, noise_px),
                              warnings=ftol_warnings(ftol), correction=lab_correction)


def noise_floor(data, res, noise_px: float | None) -> NoiseFloor | None:
    """The statistical floor at a stated noise (None without one): the same σ per position
    as the diagnosis's χ² test, σ/√n_frames where frames are counted (a mean of 30 frames is
    √30 less noisy than the stated noise)."""
    if noise_px is None:
        return None
    noise = stated_noise(data, noise_px)
    fl = statistical_floor(noise.rms_sigma_px, res.n_points, res.n_free)
    return NoiseFloor(noise.label, fl, res.rms_px / fl,
                      res.diagnosis.noise_test if res.diagnosis is not None else None)


def ftol_warnings(ftol: float | None) -> tuple[str, ...]:
    """The warning of an LM stopping rule looser than :data:`~starcal.solvers.lm.LOOSE_FTOL`."""
    if ftol is not None and ftol > LOOSE_FTOL:
        return (f"--ftol {ftol:g} is loose: the fit may stop short of the least-squares "
                f"optimum (use <= {LOOSE_FTOL:g}; MODEL.md §7)",)
    return ()


def calibrate_lab_sessions(data, method: str = "lm", *, sensor: Sensor | None = None,
                           parameters: Parameters | None = None,
                           free: Sequence[str] | None = None, thermal=None,
                           per_session: Sequence[str] = (), choose: Sequence[str] = (),
                           seed: int | None = None, ftol: float | None = None,
                           loss: str = "linear", loss_scale: float | None = None,
                           noise_px: float | None = None) -> CalibrationOutcome:
    """Calibrate one camera from several turntable sessions, with each session predicted
    from the others.

    Parameters
    ----------
    data : SessionsData
    thermal, per_session
        As for :func:`starcal.sessions.fit.calibrate_sessions`.
    choose : sequence of str, optional
        Parameters whose declaration (shared, linear in temperature, per session) the
        held-out sessions choose (:func:`starcal.sessions.select.select_declarations`); the
        table goes into ``result.details.declarations``.
    method, sensor, parameters, free, seed, ftol, loss, loss_scale, noise_px
        As for :func:`calibrate_lab`.

    Returns
    -------
    CalibrationOutcome
        ``result.details`` holds each session's held-out RMS (two sessions or more; NaN where
        the others cannot carry the thermal model).
    """
    import dataclasses

    from ..sessions.data import SessionsData
    from ..sessions.fit import calibrate_sessions, leave_one_session_out

    require_type(data, SessionsData, "calibrate_lab_sessions(data)")
    check_loss_scale(loss, loss_scale)
    options = get_method(method).with_lm_options({}, {"ftol": ftol} if ftol is not None else {})
    declarations = ()
    if choose:
        from ..sessions.select import select_declarations

        sel = select_declarations(data, choose, method, sensor=sensor, parameters=parameters,
                                  free=free, thermal=thermal, per_session=per_session,
                                  seed=seed, options=options, loss=loss,
                                  loss_scale=loss_scale)
        thermal, per_session, declarations = sel.thermal, sel.per_session, sel.rows()
    res = calibrate_sessions(data, method, sensor=sensor, parameters=parameters, free=free,
                             thermal=thermal, per_session=per_session, seed=seed,
                             options=options, loss=loss, loss_scale=loss_scale,
                             noise_px=noise_px)
    if declarations:
        res = dataclasses.replace(res, details=dataclasses.replace(
            res.details, declarations=declarations))
    if thermal:
        # Each session alone, for the report's figure of each thermal parameter against T.
        from ..sessions.details import each_alone

        values = each_alone(lambda s: calibrate(s.data, "lm", sensor=res.sensor,
                                                parameters=parameters, free=free,
                                                seed=res.seed, loss=loss),
                            data.sessions, thermal)
        res = dataclasses.replace(res, details=dataclasses.replace(res.details,
                                                                   session_values=values))
    if data.n_sessions >= 2 and res.converged:
        held = leave_one_session_out(data, res, method, sensor=res.sensor,
                                     parameters=parameters, free=free, seed=res.seed,
                                     options=options, loss=loss, loss_scale=res.loss_scale)
        res = dataclasses.replace(res, details=dataclasses.replace(res.details,
                                                                   held_out_rms_px=held))
    return CalibrationOutcome(res, None, floor=noise_floor(data, res, noise_px),
                              warnings=ftol_warnings(ftol))


__all__ = ["calibrate_lab", "calibrate_lab_sessions"]
