"""The sessions front door: one camera from several turntable sessions (remounts,
temperatures), and each session predicted from the others."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from ..core.checks import check_equations, check_noise_px, default_weights, require_type
from ..core.result import CalibrationResult
from ..core.runner import run
from ..errors import InputError
from ..lab.fit import check_lab_data, lab_parameters, stated_noise
from ..model.cameras import get_camera_model
from ..model.parameters import INSTALLATION, Parameters
from ..model.sensor import Sensor
from ..solvers import get_method
from .data import SessionsData, thermal_name
from .details import thermal_shift_px
from .problem import SessionsProblem


def check_declarations(data: SessionsData, params: Parameters,
                       thermal: Mapping[str, int], per_session: Sequence[str]) -> None:
    """Refuse thermal and per-session declarations the data cannot carry.

    Raises
    ------
    InputError
        A name that is not a free camera parameter (or an installation angle, which is
        always per session); a name both thermal and per session; a degree below 1; a
        thermal fit without every session's temperature or with fewer distinct temperatures
        than the degree + 1.
    """
    camera = [n for n in params.free_names if n not in INSTALLATION]
    for what, names in (("--thermal", list(thermal)), ("--per-session", list(per_session))):
        bad = [n for n in names if n not in camera]
        if bad:
            why = ("the installation angles are per session already" if bad[0] in INSTALLATION
                   else "not a free camera parameter")
            raise InputError(f"{what} {bad[0]}: {why}; choose among {', '.join(camera)}")
    both = sorted(set(thermal) & set(per_session))
    if both:
        raise InputError(f"{both[0]} is given both --thermal and --per-session: a parameter "
                         "is one or the other")
    for n, d in thermal.items():
        if not isinstance(d, (int, np.integer)) or isinstance(d, bool) or d < 1:
            raise InputError(f"--thermal {n}:{d!r}: the degree must be a whole number >= 1")
    if thermal:
        missing = [s.name for s in data.sessions if s.temperature_c is None]
        if missing:
            raise InputError(f"session {missing[0]}: no temperature, and --thermal needs every "
                             "session's (a '# temperature_c: 20.5' line in its file, a "
                             "temperature_c column, or --temperatures)")
        distinct = len(set(data.temperatures))
        worst = max(thermal, key=thermal.get)
        if distinct < thermal[worst] + 1:
            raise InputError(f"--thermal {worst}:{thermal[worst]} needs sessions at "
                             f"{thermal[worst] + 1} or more temperatures; these are at "
                             f"{distinct}")


def calibrate_sessions(data: SessionsData, method: str = "lm", *, sensor: Sensor | None = None,
                       parameters: Parameters | None = None, free: Iterable[str] | None = None,
                       thermal: Mapping[str, int] | None = None,
                       per_session: Sequence[str] = (),
                       reference_temperature_c: float | None = None, seed: int | None = None,
                       options: Mapping[str, Any] | None = None, loss: str = "linear",
                       loss_scale: float | None = None, noise_px: float | None = None,
                       camera_model: str | None = None) -> CalibrationResult:
    """Calibrate one camera from several turntable sessions.

    Parameters
    ----------
    data : SessionsData
        The sessions (each its own mounting: its installation angles are fitted on their own).
    method, sensor, parameters, free, seed, options, loss, loss_scale, noise_px, camera_model
        As for :func:`starcal.lab.fit.calibrate`; ``free`` names the camera's parameters and
        the installation angles (fitted per session).
    thermal : mapping of str -> int, optional
        Camera parameters polynomial in temperature, and their degree (``{"f": 1, "u0": 1}``).
    per_session : sequence of str, optional
        Camera parameters fitted per session.
    reference_temperature_c : float, optional
        ``T0`` of the thermal model (default the sessions' mean temperature).

    Returns
    -------
    CalibrationResult
        ``params`` the camera at ``T0`` and the thermal coefficients (``f_dT1``, ...);
        ``details`` a :class:`~starcal.sessions.details.SessionsDetails`.

    Raises
    ------
    InputError
        What :func:`starcal.lab.fit.calibrate` refuses, in the session that has it; what
        :func:`check_declarations` refuses; a method that needs one session (Li, two-step).
    """
    require_type(data, SessionsData, "calibrate_sessions(data)")
    check_noise_px(noise_px)
    thermal = dict(thermal or {})
    sensor = sensor or Sensor()
    params = lab_parameters(sensor, parameters, camera_model)
    model = get_camera_model(params.camera_model)
    record = get_method(method)
    if record.lab_only:
        raise InputError(f"method {record.name} fits one session (it needs the turntable "
                         "model of one mounting); use lm, woa or woa-lm for sessions")
    if not model.accepts_method(record.name):
        raise InputError(f"method {record.name} does not take the {model.name} camera model; "
                         f"it takes {', '.join(model.methods)}")
    if free is not None:
        params = params.with_free(free)
    check_declarations(data, params, thermal, per_session)
    own = [n for n in params.free_names if n in INSTALLATION or n in per_session]
    for s in data.sessions:  # each session's own checks; its equations count for its block
        check_lab_data(s.data, sensor, params, n_free=len(own))
    weights, source = default_weights(data, None)
    problem = SessionsProblem(data, params, weights, sensor=sensor, thermal=thermal,
                              per_session=per_session,
                              reference_temperature_c=reference_temperature_c)
    check_equations(data, problem.n_free, f" ({problem.n_shared} shared + "
                    f"{problem.block_size} per session)")
    return run(problem, method, seed=seed, options=options, loss=loss, loss_scale=loss_scale,
               weight_source=source, noise=stated_noise(data, noise_px))


def camera_at(result: CalibrationResult, temperature_c: float | None) -> dict[str, float]:
    """The camera parameters of a sessions result at ``temperature_c`` (deg C): ``p(T0)`` plus
    the thermal terms; the shared values where nothing is thermal."""
    d = getattr(result.details, "sessions", result.details)  # the sky's beside its images
    out = {n: v for n, v in result.params.items() if "_dT" not in n}
    if not d.thermal:
        return out
    if temperature_c is None:
        raise InputError(f"a thermal calibration (reference {d.reference_temperature_c:.2f} "
                         "deg C): give the temperature")
    dT = temperature_c - d.reference_temperature_c
    for n, deg in d.thermal.items():
        out[n] = out[n] + sum(result.params[thermal_name(n, k)] * dT ** k
                              for k in range(1, deg + 1))
    return out


def leave_one_session_out(data: SessionsData, result: CalibrationResult, method: str = "lm",
                          *, sensor: Sensor | None = None, parameters: Parameters | None = None,
                          free: Iterable[str] | None = None, seed: int | None = None,
                          options: Mapping[str, Any] | None = None,
                          camera_model: str | None = None, loss: str = "linear",
                          loss_scale: float | None = None) -> np.ndarray:
    """Each session's held-out RMS, px, shape (S,) (:func:`held_out_errors`; NaN where the
    session cannot be held out)."""
    e2 = held_out_errors(data, result, method, sensor=sensor, parameters=parameters,
                         free=free, seed=seed, options=options, camera_model=camera_model,
                         loss=loss, loss_scale=loss_scale)
    return np.array([math.sqrt(np.mean(e2[data.session == k])) for k in range(data.n_sessions)])


def held_out_errors(data: SessionsData, result: CalibrationResult, method: str = "lm", *,
                    sensor: Sensor | None = None, parameters: Parameters | None = None,
                    free: Iterable[str] | None = None, seed: int | None = None,
                    options: Mapping[str, Any] | None = None,
                    camera_model: str | None = None, loss: str = "linear",
                    loss_scale: float | None = None) -> np.ndarray:
    """Each session predicted from the others (the training fits and the held-out
    mounting with ``loss``, as the fit judged): the camera fitted without it (its thermal and
    per-session declarations those of ``result``), evaluated at the session's temperature, a
    per-session parameter at the mean of the other sessions' values (all the others say of a
    new session), and only the session's mounting (its installation angles) fitted to its
    positions.

    Returns
    -------
    ndarray, shape (N,)
        Each position's squared held-out residual (x² + y²), px²; NaN for the positions of a
        session the others cannot predict (a thermal degree their temperatures do not carry,
        a training fit that did not converge).
    """
    from ..lab.fit import calibrate

    d = result.details
    sensor = sensor or result.sensor
    base = lab_parameters(sensor, parameters, camera_model)
    if free is not None:
        base = base.with_free(free)
    own = [n for n in base.free_names if n in INSTALLATION]
    out = np.full(len(data), np.nan)
    for k, s in enumerate(data.sessions):
        train = data.without(k)
        thermal = dict(d.thermal)
        # A thermal degree needs as many temperatures as the degree + 1 among the others.
        if thermal and len(set(train.temperatures)) < max(thermal.values()) + 1:
            continue
        fit = calibrate_sessions(train, method, sensor=sensor, parameters=base,
                                 thermal=thermal, per_session=d.per_session,
                                 reference_temperature_c=d.reference_temperature_c,
                                 seed=seed, options=options, loss=loss,
                                 loss_scale=loss_scale)
        if not fit.converged:
            continue
        cam = camera_at(fit, s.temperature_c)
        fd = fit.details
        for n in d.per_session:
            cam[n] = float(np.mean(fd.blocks[:, fd.block_names.index(n)]))
        held = base.replace(**{n: v for n, v in cam.items() if n in base.names})
        test = calibrate(s.data, "lm", sensor=sensor, parameters=held.with_free(own),
                         seed=seed, loss=loss, loss_scale=loss_scale)
        out[data.offsets[k]:data.offsets[k + 1]] = np.sum(test.residuals ** 2, axis=1)
    return out


__all__ = ["calibrate_sessions", "camera_at", "check_declarations", "held_out_errors",
           "leave_one_session_out", "thermal_shift_px"]
