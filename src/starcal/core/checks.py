"""Checks that every kind of calibration data goes through (lab and night sky alike).

Each check raises one :class:`~starcal.errors.InputError` that names the file and line (through
the data's ``row_label``) and says what is wrong.  The kind-specific checks (turntable angles,
stars per image, ...) live beside their data; these are the ones they share.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError, InputTypeError
from ..model.sensor import Sensor

Array = NDArray[np.float64]

#: Observed centroids may lie this far outside the detector (px) before they count as bad input.
OFF_DETECTOR_MARGIN_PX = 2.0


def set_float_columns(obj: object, names: Iterable[str], n: int) -> None:
    """Make attributes of a frozen dataclass float arrays of one length (for ``__post_init__``).

    Parameters
    ----------
    obj : object
        The (frozen) dataclass instance.
    names : iterable of str
        Attributes to convert; those that are None (optional, absent) stay None.
    n : int
        The length each must have.

    Raises
    ------
    ValueError
        An attribute whose shape is not ``(n,)``.
    """
    for a in names:
        v = getattr(obj, a)
        if v is not None:
            v = np.asarray(v, dtype=float)
            if v.shape != (n,):
                raise ValueError(f"{a} has shape {v.shape}, expected ({n},)")
            # Frozen dataclasses refuse ordinary assignment, even in __post_init__.
            object.__setattr__(obj, a, v)


def require_type(obj: Any, cls: type, what: str) -> None:
    """Raise :class:`InputError` (also a TypeError) unless ``obj`` is a ``cls``, with the
    likely fix: an object that holds one (a simulation's ``data`` or ``matches``, a
    calibration result to be made a ``Calibration``) is named.

    Parameters
    ----------
    what : str
        The argument as a user would name it (``"calibrate(data)"``).
    """
    if isinstance(obj, cls):
        return
    hint = ""
    for attr in ("data", "matches"):
        if isinstance(getattr(obj, attr, None), cls):
            hint = f"; pass its .{attr}"
            break
    else:
        if cls.__name__ == "Calibration" and hasattr(obj, "sigma_is_scale"):
            hint = "; make one with Calibration.from_result(result)"
        elif cls.__name__ == "LabData" and hasattr(obj, "ra"):
            hint = "; night-sky matches go to starcal.fit_sky"
        elif cls.__name__ == "SkyMatches" and hasattr(obj, "theta1"):
            hint = "; turntable data go to starcal.calibrate"
    raise InputTypeError(f"{what} must be a {cls.__name__}, got {type(obj).__name__}{hint}")


#: The smallest centroid σ a user may state, px: far below any real centroid's, far above
#: where the statistical floor and χ² underflow or overflow.
MIN_NOISE_PX = 1e-9


def quiet_numpy(func: Callable) -> Callable:
    """``func`` with numpy's floating-point warnings off: a front door's overflow or 0/0 is
    NaN that it judges (and names) itself, never a ``RuntimeWarning`` with a path into
    starcal."""
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with np.errstate(all="ignore"):
            return func(*args, **kwargs)

    return wrapper


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def require_number(value: Any, what: str, expected: str = "a number") -> None:
    """Raise :class:`InputTypeError` unless ``value`` is a real number (not a bool, not a
    string: ``"0.04"`` is refused, naming ``what`` and ``expected``)."""
    import numbers

    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputTypeError(f"{what} must be {expected}, got {type(value).__name__} "
                             f"{_shown(value)}" + (f" (write {value.strip()} without the "
                                                   "quotes)" if isinstance(value, str) else ""))


def require_names(names: Any, what: str, example: str = "['f', 'u0', 'v0', 'q1']") -> tuple:
    """The parameter names of ``names`` as a tuple of str (a string is a comma-separated
    list: ``"f,u0,v0"``); :class:`InputTypeError` unless it is a string or an iterable of
    strings (a number is refused, naming ``what``)."""
    if isinstance(names, str):
        return tuple(n.strip() for n in names.split(",") if n.strip())
    bad = isinstance(names, bytes) or not isinstance(names, Iterable)
    if not bad:
        names = tuple(names)
        bad = not all(isinstance(n, str) for n in names)
    if bad:
        raise InputTypeError(f"{what} must be a list of parameter names such as {example}, "
                             f"got {type(names).__name__} {_shown(names)}")
    return names


def require_resolution(resolution: Any, what: str) -> Any:
    """``resolution`` itself; :class:`InputTypeError` unless it is a pair of numbers
    (``"1024x768"`` and None are refused, naming ``what``; the values are judged by the
    data's checks)."""
    import numbers

    ok = (not isinstance(resolution, (str, bytes)) and isinstance(resolution, Iterable))
    if ok:
        pair = tuple(resolution)
        ok = len(pair) == 2 and all(
            isinstance(v, numbers.Real) and not isinstance(v, bool) for v in pair)
    if not ok:
        hint = ""
        if isinstance(resolution, str) and "x" in resolution.lower():
            w, _, h = resolution.lower().partition("x")
            hint = f" (write ({w.strip()}, {h.strip()}))"
        raise InputTypeError(f"{what} must be the detector's (width, height) in px, such as "
                             f"(1024, 768), got {type(resolution).__name__} "
                             f"{_shown(resolution)}{hint}")
    return resolution


def pixel_arrays(x: Any, y: Any, what: str) -> tuple[Array, Array]:
    """``x`` and ``y`` as float arrays of one shape; :class:`InputTypeError` for what is not
    numbers, :class:`InputError` for shapes that differ (no silent broadcasting)."""
    arrays = []
    for name, v in (("x", x), ("y", y)):
        try:
            if isinstance(v, (str, bytes)):
                raise ValueError
            arrays.append(np.asarray(v, dtype=float))
        except (TypeError, ValueError):
            raise InputTypeError(f"{what}: {name} must be a number or an array of numbers "
                                 f"(the pixel's {'column' if name == 'x' else 'row'}, px), "
                                 f"got {type(v).__name__} {_shown(v)}") from None
    X, Y = arrays
    if X.shape != Y.shape:
        raise InputError(f"{what}: x and y must have the same shape (one column and one row "
                         f"per pixel), got {X.shape} and {Y.shape}")
    return X, Y


def check_noise_px(value: Any, what: str = "noise_px") -> None:
    """Raise :class:`InputError` unless a stated centroid σ ``value`` (px) is finite and at
    least :data:`MIN_NOISE_PX`; ``what`` names it in the message (:class:`InputTypeError`
    for what is not a number)."""
    if value is not None:
        require_number(value, what, f"a number of px >= {MIN_NOISE_PX:g}")
    if value is not None and not (math.isfinite(value) and value >= MIN_NOISE_PX):
        raise InputError(f"{what} must be a finite number of px >= {MIN_NOISE_PX:g} (no "
                         f"centroid is known better), got {value!r}")


def resolve_seed(seed: Any) -> int:
    """The seed to use: ``seed`` checked, or one drawn from fresh entropy when it is None.

    Drawing it here (rather than leaving it to numpy) lets every result say which seed it used,
    so that it can be reproduced.

    Raises
    ------
    InputError
        A seed that is not a whole number >= 0.
    """
    if seed is None:
        return int(np.random.SeedSequence().generate_state(1)[0])
    if isinstance(seed, bool) or not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise InputError(f"seed must be a whole number >= 0, got {seed!r}")
    return int(seed)


def check_finite(data: Any, names: Iterable[str]) -> None:
    """Raise naming the first row whose column ``name`` (an attribute of ``data``) is not finite."""
    for name in names:
        bad = np.flatnonzero(~np.isfinite(getattr(data, name)))
        if bad.size:
            raise InputError(f"{data.row_label(int(bad[0]))}: {name} is not a finite number")


def check_equations(data: Any, n_free: int, detail: str = "") -> None:
    """Raise unless the ``2 N`` equations of ``data`` outnumber the ``n_free`` unknowns."""
    if n_free == 0:
        raise InputError("no parameter is free: nothing to calibrate")
    n = len(data)
    if 2 * n <= n_free:
        raise InputError(f"{data.source}: {n} {data.point_noun}s give {2 * n} equations, too "
                         f"few for {n_free} free parameters{detail}")


def check_on_detector(x, y, sensor: Sensor, row_label: Callable[[int], str], whose: str = "the",
                      hint: str = "; wrong --resolution?") -> None:
    """Raise :class:`InputError` naming the first centroid off the detector.

    Parameters
    ----------
    x, y : ndarray, shape (N,)
        Centroids, px.
    sensor : Sensor
    row_label : callable
        ``i -> str`` naming point ``i`` (file and line) in the message.
    whose, hint : str
        Words around the detector in the message ("the calibration's", a hint to append).
    """
    off = np.flatnonzero(~sensor.contains(x, y, OFF_DETECTOR_MARGIN_PX))
    if off.size:
        i = int(off[0])
        w, h = sensor.resolution_px
        raise InputError(f"{row_label(i)}: centroid ({x[i]:g}, {y[i]:g}) px is off {whose} "
                         f"{w}x{h} detector ({off.size} such point(s)){hint}")


def spread_in_two_dimensions(xy: Array) -> bool:
    """Whether points ``xy`` (N, 2) span a plane, not a line or a point.

    The singular values of the centred points are the square roots of their scatter matrix's
    eigenvalues, so ``s_min > 1e-3 s_max`` is ``λ_min > 1e-6 λ_max`` (the 2 × 2 eigenvalues in
    closed form: a tenth of an SVD's time; the sky's check per image is the same,
    :func:`starcal.sky.fit.spread_per_image`).
    """
    c = np.asarray(xy, dtype=float)
    if c.ndim != 2 or c.shape[1] != 2 or len(c) < 2:
        return False
    c = c - c.mean(axis=0)
    dx, dy = c[:, 0], c[:, 1]
    sxx, syy, sxy = float(dx @ dx), float(dy @ dy), float(dx @ dy)
    half_tr = 0.5 * (sxx + syy)
    disc = math.sqrt(max(0.25 * (sxx - syy) ** 2 + sxy * sxy, 0.0))
    lmax, lmin = half_tr + disc, half_tr - disc
    return bool(lmax > 0 and lmin > 1e-6 * lmax)


def check_sigma(data: Any) -> None:
    """Raise where a given per-point σ (``data.sigma``) is not finite and > 0."""
    sigma = getattr(data, "sigma", None)
    if sigma is not None:
        bad = np.flatnonzero(~(np.isfinite(sigma) & (sigma > 0)))
        if bad.size:
            raise InputError(f"{data.row_label(int(bad[0]))}: sigma must be finite and > 0")


def default_weights(data: Any, weights: Any = None) -> tuple[Array | None, str | None]:
    """Per-point weights and where they come from.

    Given ones (checked) are ``"given"``; else 1/σ from the data's ``sigma``, ``"sigma"``;
    else √n_frames where lab positions average different numbers of frames, ``"frames"`` (a
    mean of n frames has σ/√n); else none.  Weights are relative: the covariance rule rescales
    by the residual variance.  The fit's ``sigma_px`` then means: a dimensionless scale of the
    given σ (given, sigma), the per-frame σ in px (frames: position i has ``sigma_px / √n_i``),
    or the per-point σ in px (none).

    Returns
    -------
    weights : ndarray, shape (N,), or None
    source : {"given", "sigma", "frames"} or None
    """
    n = len(data)
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        if w.shape != (n,):
            raise InputError(f"weights must have one value per {data.point_noun}, shape ({n},); "
                             f"got shape {w.shape}")
        bad = np.flatnonzero(~(np.isfinite(w) & (w > 0)))
        if bad.size:
            raise InputError(f"weights must be finite and > 0; {data.row_label(int(bad[0]))} "
                             f"has {w[bad[0]]:g}")
        return w, "given"
    if getattr(data, "sigma", None) is not None:
        return 1.0 / data.sigma, "sigma"
    frames = getattr(data, "n_frames", None)
    if frames is not None and np.ptp(frames) > 0:
        return np.sqrt(frames.astype(float)), "frames"
    return None, None


__all__ = ["MIN_NOISE_PX", "OFF_DETECTOR_MARGIN_PX", "check_equations", "check_noise_px", "check_finite", "check_on_detector",
           "check_sigma", "default_weights", "require_type", "resolve_seed", "set_float_columns",
           "spread_in_two_dimensions"]
