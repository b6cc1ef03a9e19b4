"""The night-sky sessions front door: one camera from several nights of matches."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from ..core.checks import default_weights, resolve_seed
from ..core.result import CalibrationResult
from ..core.runner import run
from ..errors import InputError
from ..model.cameras import get_camera_model
from ..sky.fit import check_sky_data, model_free, sky_sensor
from ..sky.problem import SkyProblem
from ..sky.init import initialise, sky_parameters
from ..solvers import sky_methods
from .sky_problem import SkySession, SkySessionsProblem, combined_matches


def calibrate_sky_sessions(sessions: Sequence[SkySession], resolution: tuple[int, int],
                           free: Iterable[str] | None = None, *,
                           thermal: Mapping[str, int] | None = None,
                           reference_temperature_c: float | None = None,
                           fov_deg: float | None = None, method: str = "lm",
                           seed: int | None = None, options: Mapping[str, Any] | None = None,
                           loss: str = "linear", loss_scale: float | None = None,
                           camera_model: str | None = None) -> CalibrationResult:
    """Calibrate one camera from several nights, its intrinsics shared or polynomial in the
    sessions' temperatures.

    Parameters
    ----------
    sessions : sequence of SkySession
        At least one; apparent places applied to each where known (all in one frame).
    resolution : (int, int)
    free : iterable of str, optional
        Free intrinsics (default f, u0, v0).
    thermal : mapping of str -> int, optional
        Intrinsics polynomial in temperature and their degree; every session then needs a
        temperature, and sessions at degree + 1 temperatures or more.
    reference_temperature_c : float, optional
    fov_deg, method, seed, options, loss, loss_scale, camera_model
        As for :func:`starcal.sky.fit.fit_sky`.

    Returns
    -------
    CalibrationResult
        ``details``: :class:`~starcal.sessions.details.SkySessionsDetails`.

    Raises
    ------
    InputError
        No session, two of one name; what :func:`~starcal.sky.fit.check_sky_data` refuses in
        a session; a thermal name that is not a free intrinsic, a degree below 1, missing
        temperatures or too few; a method that cannot fit the sky.
    """
    sessions = tuple(sessions)
    if not sessions:
        raise InputError("no session to calibrate")
    names = [s.name for s in sessions]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(f"two sessions are named {twice[0]!r}: give each its own name")
    model = get_camera_model(camera_model)
    free = model_free(camera_model=model.name) if free is None else tuple(free)
    thermal = dict(thermal or {})
    bad = [n for n in thermal if n not in free]
    if bad:
        raise InputError(f"--thermal {bad[0]}: not a free intrinsic; choose among "
                         f"{', '.join(free)}")
    for n, d in thermal.items():
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 1:
            raise InputError(f"--thermal {n}:{d!r}: the degree must be a whole number >= 1")
    if thermal:
        missing = [s.name for s in sessions if s.temperature_c is None]
        if missing:
            raise InputError(f"session {missing[0]}: no temperature, and --thermal needs every "
                             "session's (a '# temperature_c: 20.5' line in its file, or "
                             "--temperatures)")
        need = max(thermal.values()) + 1
        if len({s.temperature_c for s in sessions}) < need:
            raise InputError(f"--thermal needs sessions at {need} or more temperatures")
    if method not in sky_methods():
        raise InputError(f"method {method!r} cannot fit the sky; choose among "
                         f"{', '.join(sky_methods())}")
    for s in sessions:
        check_sky_data(s.matches, resolution, len(free))
    seed = resolve_seed(seed)
    both = combined_matches(sessions)
    # Each night started in its own frame (its apparent places), the focal length their median.
    starts = [initialise(s.matches, resolution, fov_deg, seed=seed, camera_model=model.name)
              for s in sessions]
    f = float(np.median([st.f for st in starts]))
    params = sky_parameters(resolution, f, free=free, camera_model=model.name)
    weights, source = default_weights(both, None)
    problem = SkySessionsProblem(sessions, params, np.concatenate([st.R0 for st in starts]),
                                 weights, sensor=sky_sensor(resolution, f), thermal=thermal,
                                 reference_temperature_c=reference_temperature_c)
    notes = tuple(dict.fromkeys(n for st in starts for n in st.notes))
    return run(problem, method, seed=seed, options=options, loss=loss, loss_scale=loss_scale,
               weight_source=source, notes=notes)


def sky_held_out_errors(sessions: Sequence[SkySession], result: CalibrationResult,
                        resolution: tuple[int, int], free: Iterable[str], *,
                        fov_deg: float | None = None, method: str = "lm",
                        seed: int | None = None, camera_model: str | None = None
                        ) -> np.ndarray:
    """Each night predicted from the others: the camera fitted without it (``result``'s
    thermal declaration and reference temperature), evaluated at the night's temperature,
    and only its images' attitudes fitted to its stars.

    Returns
    -------
    ndarray, shape (N,)
        Each star's squared held-out residual (x² + y²), px², in the sessions' order; NaN for
        a night the others cannot predict (their temperatures too few for the thermal degree,
        a training fit that did not converge).
    """
    from .fit import camera_at

    d = result.details.sessions
    free = tuple(free)
    out = []
    for j, s in enumerate(sessions):
        n = len(s.matches)
        train = tuple(x for k, x in enumerate(sessions) if k != j)
        thermal = dict(d.thermal)
        if thermal and len({x.temperature_c for x in train}) < max(thermal.values()) + 1:
            out.append(np.full(n, np.nan))
            continue
        fit = calibrate_sky_sessions(train, resolution, free, thermal=thermal,
                                     reference_temperature_c=d.reference_temperature_c,
                                     fov_deg=fov_deg, method=method, seed=seed,
                                     camera_model=camera_model)
        if not fit.converged:
            out.append(np.full(n, np.nan))
            continue
        cam = camera_at(fit, s.temperature_c)
        start = initialise(s.matches, resolution, fov_deg, seed=seed,
                           camera_model=fit.parameters.camera_model)
        # The camera the others predict, however far a poor candidate carries it: no box.
        model = fit.parameters.camera_model
        held = sky_parameters(resolution, start.f, free=(), camera_model=model)
        held = held.with_bounds(**{n: (-np.inf, np.inf) for n in held.names}).replace(
            **{n: v for n, v in cam.items() if n in held.names})
        w, _ = default_weights(s.matches, None)
        problem = SkyProblem(s.matches, held, start.R0, w, sensor=sky_sensor(resolution,
                                                                             cam["f"]))
        test = run(problem, "lm", seed=seed, check=False, uncertainties=False)
        out.append(np.sum(test.residuals ** 2, axis=1))
    return np.concatenate(out)


def select_sky_declarations(sessions: Sequence[SkySession], resolution: tuple[int, int],
                            names: Sequence[str], free: Iterable[str], *,
                            thermal: Mapping[str, int] | None = None,
                            fov_deg: float | None = None, method: str = "lm",
                            seed: int | None = None, camera_model: str | None = None):
    """How each intrinsic of ``names`` varies over the nights: shared or linear in
    temperature (:func:`starcal.sessions.select.choose_declarations`, each candidate held
    out night by night by :func:`sky_held_out_errors`)."""
    from .select import choose_declarations

    free = tuple(free)

    def fit_and_hold_out(th, ps):
        fit = calibrate_sky_sessions(sessions, resolution, free, thermal=th, fov_deg=fov_deg,
                                     method=method, seed=seed, camera_model=camera_model)
        return fit, sky_held_out_errors(sessions, fit, resolution, free, fov_deg=fov_deg,
                                        method=method, seed=fit.seed,
                                        camera_model=camera_model)

    return choose_declarations(names, fit_and_hold_out, [s.temperature_c for s in sessions],
                               thermal=thermal, options_of=("shared", "linear"))


__all__ = ["calibrate_sky_sessions", "select_sky_declarations", "sky_held_out_errors"]
