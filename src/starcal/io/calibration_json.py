"""The calibration file, ``starcal.calibration/1`` (MODEL.md §8): one writer and one reader for
lab and night-sky calibrations alike.

::

    {"format": "starcal.calibration/1",
     "sensor": {"pixel_size_mm": [Dx, Dy], "resolution_px": [width, height]},
     "parameters": {"f": ..., ..., "alpha": ..., "beta": ...},
     "stderr": {...free parameters only...},
     "fit": {"method": ..., "rms_px": ..., "n_points": ..., "converged": ..., ...}}

Further keys written by :func:`fields_from_result` (extensions of version 1; readers ignore what they
do not know): ``sensor.focal_length_nominal_mm``; in ``fit`` the kind of data (``kind``:
``"lab"`` or ``"sky"``), ``rms_arcsec``; ``converged`` means the calibration can be used: the
solver converged (``solver_converged``) *and* the answer passed the checks of
:mod:`starcal.core.diagnosis` (``diagnosis``: ``noise_like``, null for a fit that did not
converge, whose residuals are not judged; whiteness, shift under a robust loss, pinned
parameters, causes, and ``noise_test`` where a noise was stated: its χ², degrees of freedom,
bounds and false-alarm rate); the solver's status, message and counts, the seed of its
random numbers (``seed``), the weights (``weights``) and residual scale (``sigma_px`` in px, or
``residual_scale``, dimensionless, for a fit weighted by given σ), ``noise_px`` (the implied
noise of one point) and, where the points are means of ``n_frames`` frames,
``noise_per_frame_px`` (the implied noise of one frame), the loss
(``loss``, ``loss_scale_px``), ``robust_sigma_px`` and ``bic``; ``units`` (each parameter's
unit: mm on a turntable, pixel units on the sky); ``correlation`` (names and matrix of the free
parameters); ``outliers`` (``threshold_robust_sigma``, its ``false_alarm_rate`` over the whole
data set, and the ``flagged`` points, each with its
index, file line, centroid, residual in px and in robust σ, and the turntable angles or the image
and catalogue RA/Dec); ``cross_validation`` (scheme, folds, held-out RMS); ``pointing_uncertainty``
(the 1σ angle between the true and the calibrated direction of a star on a grid over the
detector, :mod:`starcal.core.pointing`: ``x_px``, ``y_px``, ``absolute_arcsec`` and
``relative_arcsec``, rows following ``y_px``, and the ``alignment`` the relative map uses).
A kind of problem adds its own blocks (its result's ``details``,
:meth:`starcal.core.details.Details.json_entries`; this writer names no kind).  ``correction`` is null (no
correction surface beyond the camera model) or, after ``--correction``, the object of
:meth:`starcal.model.correction.Correction.to_json` (``kind``, the spline's grid and
coefficients, the S-curve's amplitudes, the smoothing and the cross-validation without/with),
and ``correction_selection`` every candidate's figures and the rule.
Night-sky files
(:class:`starcal.sky.details.SkyDetails`) also hold ``attitudes`` (one rotation per image, with the image's
``time_utc`` where the matches gave times), ``attitude_convention`` and, after a model
selection, ``model_selection``.  A night-sky file's parameters are f, u0, v0, q1, q2, p1, p2 in
pixel units, with ``pixel_size_mm`` [1, 1]; its ``apparent_place`` block says what was
corrected (:func:`starcal.sky.apparent.apparent_place_json`: the attitudes' frame, site,
weather, a fitted refraction constant and zenith with their stderr), and where the attitudes
map a frame other than J2000 (apparent places) each gives ``R_frame_to_sensor`` instead of
``R_sky_to_sensor``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..model.cameras import CAMERA_MODELS, DEFAULT_CAMERA_MODEL, get_camera_model
from ..model.parameters import DISTORTION, PARAMETER_NAMES, PINHOLE
from ..model.sensor import Sensor
from .atomic import write_text

FORMAT = "starcal.calibration/1"
#: Parameters a file must give (MODEL.md §8); night-sky files omit the installation angles.
_REQUIRED = PINHOLE + DISTORTION


# -- writing ----------------------------------------------------------------------------------
def _noise_test(test) -> dict[str, Any] | None:
    """The stated-noise test of the diagnosis (check 4), or None where no noise was stated."""
    if test is None:
        return None
    from ..core.diagnosis import NOISE_FALSE_ALARM

    return {"stated_noise": test.label, "chi2": test.chi2, "dof": test.dof,
            "lower": test.lower, "upper": test.upper, "false_alarm_rate": NOISE_FALSE_ALARM}


def fields_from_result(result, *, cv=None, selection=None, pointing=None) -> dict[str, Any]:
    """The fields of the :class:`~starcal.calibration.Calibration` a
    :class:`~starcal.core.result.CalibrationResult` found, lab or sky, with its cross-validation
    and model selection where given: the keyword arguments of its constructor (this format
    module builds no object of the layer above it; ``Calibration.from_result`` does).

    ``fit`` records the seed of the method's random numbers (``seed``), so that the fit can be
    repeated, and the residual scale: ``sigma_px`` (px; per frame when positions are weighted by
    their frame counts) or ``residual_scale`` (dimensionless, about 1 when the given σ are
    right) for a fit weighted by σ; ``weights`` says which.  ``pointing``: the result's
    :class:`~starcal.core.pointing.PointingOutcome` where the caller has it (computed here
    otherwise).
    """
    from ..core.robust import FALSE_ALARM_RATE

    seed = getattr(result, "seed", None)
    scale_key = "residual_scale" if result.sigma_is_scale else "sigma_px"
    diag = result.diagnosis
    # The headline first: a robust fit's RMS over the points it does not flag (the flagged
    # ones would dominate), then every point's.
    fit = {"method": result.method, "kind": result.kind,
           "rms_unflagged_px": result.rms_unflagged_px,
           "rms_unflagged_arcsec": result.rms_unflagged_arcsec,
           "n_flagged": result.n_flagged, "rms_px": result.rms_px,
           "rms_arcsec": result.rms_arcsec, "n_points": result.n_points,
           "converged": bool(result.success), "solver_converged": bool(result.converged),
           "diagnosis": None if diag is None else {
               "noise_like": diag.noise_like, "whiteness": jsonable(diag.whiteness),
               "robust_shift_stderr": jsonable(diag.robust_shift), "pinned": list(diag.pinned),
               "causes": list(diag.causes), "noise_test": _noise_test(diag.noise_test)},
           "status": result.status,
           "message": result.message, "n_free": result.n_free,
           "seed": int(seed) if seed is not None else None,
           "weights": result.weight_source, scale_key: result.sigma_px,
           "iterations": result.nit, "function_evaluations": result.nfev,
           "jacobian_evaluations": result.njev, "loss": result.loss,
           "loss_scale_px": result.loss_scale, "robust_sigma_px": result.robust_sigma_px,
           "noise_px": result.noise_px, "bic": result.bic}
    if result.noise_per_frame_px is not None:
        fit["noise_per_frame_px"] = result.noise_per_frame_px
    extra: dict[str, Any] = {
        # No correction surface on top of the camera model yet (issue 19): null says so.
        "correction": None,
        "units": dict(result.units),
        "correlation": {"names": list(result.free_names),
                        "matrix": jsonable(result.correlation)},
        "outliers": {"threshold_robust_sigma": result.outlier_threshold,
                     "false_alarm_rate": FALSE_ALARM_RATE,
                     "flagged": [jsonable(dataclasses.asdict(o)) for o in result.outliers]}}
    pointing = _pointing_of(result) if pointing is None else (
        None if pointing.map is None else pointing.map.to_json())
    if pointing is not None:
        extra["pointing_uncertainty"] = pointing
    if cv is not None:
        extra["cross_validation"] = {
            "scheme": cv.scheme, "k": cv.k, "rms_px": cv.rms_px,
            "rms_inliers_px": cv.rms_inliers_px, "expected_rms_px": cv.expected_rms_px,
            "fold_rms_px": [float(v) for v in cv.fold_rms_px], "converged": bool(cv.converged)}
    details = result.details
    if details is not None:  # the kind's own blocks (starcal.core.details.Details)
        fit_entries, top = details.json_entries(result, cv)
        fit.update(jsonable(dict(fit_entries)))
        top = dict(top)
        note = top.pop("units_note", None)
        if note:
            extra["units"]["note"] = note
        extra.update(jsonable(top))
    if selection is not None:
        extra["model_selection"] = {
            "chosen": selection.chosen, "by_bic": selection.by_bic,
            "rule": selection.rule, "scheme": selection.scheme,
            "candidates": [{"name": c.name, "free": list(c.fit.free_names),
                            "n_free": c.fit.n_free, "rms_px": c.fit.rms_px,
                            "held_out_rms_px": c.held_out_rms_px, "bic": c.bic,
                            "converged": bool(c.fit.success),
                            "solver_converged": bool(c.fit.converged)}
                           for c in selection.candidates]}
    # The camera model's parameters only: the sky's refraction ones are in apparent_place.
    model = get_camera_model(getattr(result.parameters, "camera_model", None))
    names = PARAMETER_NAMES if model.name == "brown" else model.names
    if result.kind == "lab":  # a lab fit of any model: its own names, with the angles
        names = tuple(result.parameters.names)
    camera = {k: v for k, v in result.params.items() if k in names}
    return dict(sensor=result.sensor, parameters=camera,
                stderr={k: v for k, v in result.stderr.items() if k in camera}, fit=fit,
                extra=extra, camera_model=model.name)


def _raw_dict(cal) -> dict[str, Any]:
    # to_dict before jsonable: numpy values and non-finite floats still in it.
    d: dict[str, Any] = {
        "format": FORMAT,
        "camera_model": cal.camera_model,
        "sensor": {"pixel_size_mm": list(cal.sensor.pixel_size_mm),
                   "resolution_px": list(cal.sensor.resolution_px),
                   "focal_length_nominal_mm": cal.sensor.focal_length_mm},
        "parameters": {k: float(v) for k, v in cal.parameters.items()},
        "stderr": dict(cal.stderr),
        "fit": dict(cal.fit),
    }
    d.update(cal.extra)
    return d


def to_dict(cal) -> dict[str, Any]:
    """The JSON object of a calibration."""
    d = _raw_dict(cal)
    for key in ("stderr", "fit"):
        d[key] = {k: jsonable(v) for k, v in d[key].items()}
    d.update(jsonable(cal.extra))
    return d


def _written_as_is(d: dict[str, Any]) -> bool:
    # to_dict leaves "sensor" and "parameters" as they are: json refuses a non-finite float there.
    vals = [*d["parameters"].values(), d["sensor"]["focal_length_nominal_mm"],
            *d["sensor"]["pixel_size_mm"], *d["sensor"]["resolution_px"]]
    return all(v is None or (isinstance(v, (int, float)) and math.isfinite(v)) for v in vals)


def dumps(cal) -> str:
    """The text of the JSON file (no NaN or infinity: those are written as null).

    The text of ``json.dumps(to_dict(cal), indent=2, allow_nan=False)``, to the character, made
    by :func:`encode_indented` in one walk of the tree.
    """
    d = _raw_dict(cal)
    if not _written_as_is(d):
        return json.dumps(to_dict(cal), indent=2, allow_nan=False) + "\n"  # json's own error
    return encode_indented(d) + "\n"


class _NotPlain(Exception):
    """A value :func:`encode_indented` leaves to :mod:`json` (a tuple, a key not a str, ...)."""


def encode_indented(v: Any) -> str:
    """``json.dumps(jsonable(v), indent=2, allow_nan=False)``, character for character, faster.

    :mod:`json` writes indented text with its pure-Python encoder (its C encoder does not
    indent), one generator per container, after :func:`jsonable` has copied the whole tree
    once.  This walks the tree once, converting as :func:`jsonable` does and appending to one
    list.  What it does not know how to write exactly as :mod:`json` does (a tuple, a key that
    is not a ``str``, a type :func:`jsonable` leaves alone) it hands, whole, to :mod:`json`.

    Parameters
    ----------
    v : Any
        Dicts, lists, numpy arrays and scalars, floats (non-finite written as null), ints,
        bools, None and str.

    Returns
    -------
    str

    Raises
    ------
    TypeError, ValueError
        As ``json.dumps`` does, for what JSON cannot hold.
    """
    out: list[str] = []
    try:
        _encode(v, out, "\n")
    except _NotPlain:
        return json.dumps(jsonable(v), indent=2, allow_nan=False)
    return "".join(out)


_ATOMS = {True: "true", False: "false", None: "null"}
_str = json.encoder.encode_basestring_ascii
_float_repr = float.__repr__
_int_repr = int.__repr__
_isfinite = math.isfinite


def _encode(v: Any, out: list[str], nl: str) -> None:
    # nl: a newline and the indentation of the line v starts on.
    t = type(v)
    if t is float:
        out.append(_float_repr(v) if _isfinite(v) else "null")
    elif t is str:
        out.append(_str(v))
    elif t is int:
        out.append(_int_repr(v))
    elif v is None or t is bool:
        out.append(_ATOMS[v])
    elif t is dict:
        if not v:
            out.append("{}")
            return
        inner = nl + "  "
        sep = "{" + inner
        for k, x in v.items():
            if type(k) is not str:
                raise _NotPlain
            out.append(sep + _str(k) + ": ")
            _encode(x, out, inner)
            sep = "," + inner
        out.append(nl + "}")
    elif t is list:
        if not v:
            out.append("[]")
            return
        inner = nl + "  "
        sep = "[" + inner
        for x in v:
            tx = type(x)
            if tx is float:  # the common case, inline
                out.append(sep + (_float_repr(x) if _isfinite(x) else "null"))
            else:
                out.append(sep)
                _encode(x, out, inner)
            sep = "," + inner
        out.append(nl + "]")
    elif t is np.ndarray:
        _encode(jsonable(v), out, nl)
    else:
        j = jsonable(v)
        if type(j) is t:  # jsonable keeps it (a tuple, a str subclass, ...): json's call
            raise _NotPlain
        _encode(j, out, nl)


def save(cal, path: str | os.PathLike) -> None:
    """Write the JSON file atomically."""
    write_text(path, dumps(cal))


# -- reading ----------------------------------------------------------------------------------
class _DuplicateKey(ValueError):
    pass


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


def read_fields(path: str | os.PathLike) -> dict[str, Any]:
    """Read a ``starcal.calibration/1`` JSON file, with a clear error for anything amiss: the
    keyword arguments of :class:`~starcal.calibration.Calibration` (see :func:`fields_from_dict`)."""
    p = Path(path)
    try:
        # A BOM from an editor is harmless; a key given twice is not (JSON keeps the last).
        d = json.loads(p.read_text(encoding="utf-8-sig"), object_pairs_hook=_unique_keys)
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a folder, not a calibration JSON file") from None
    except _DuplicateKey as e:
        raise InputError(f"{p}: key {e.args[0]!r} appears twice in one object; which value "
                         "is meant?") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{p}: not a JSON file ({e})") from None
    except OSError as e:
        raise InputError(f"{p}: cannot read ({e.strerror})") from None
    return fields_from_dict(d, str(p))


def fields_from_dict(d: Any, source: str = "<calibration>") -> dict[str, Any]:
    """The fields of a calibration (the keyword arguments of
    :class:`~starcal.calibration.Calibration`) from the parsed JSON of a
    ``starcal.calibration/1`` file.

    Every section is type-checked, so that a malformed file is one :class:`InputError`
    naming ``source`` and the key, never a crash later or a silently changed value.

    Parameters
    ----------
    d : any
        The parsed JSON.
    source : str
        File name for messages.

    Returns
    -------
    fields : dict
        ``sensor``, ``parameters``, ``stderr``, ``fit``, ``extra``, ``source``, ``camera_model``.

    Raises
    ------
    InputError
        Not a calibration; a section that is not an object; a sensor that is not
        ``pixel_size_mm`` 2 positive finite numbers and ``resolution_px`` 2 whole numbers; a
        parameter missing, not a finite number, or ``f`` (``Dx``, ``Dy``) not positive; a
        stderr that is not a number >= 0 or null, or names no parameter; a ``fit`` entry of
        the wrong type.
    """
    fmt = d.get("format") if isinstance(d, dict) else None
    if isinstance(fmt, str) and fmt.startswith("starcal.calibration/") and fmt != FORMAT:
        version = fmt.rsplit("/", 1)[1]
        if version.isdigit() and int(version) > 1:
            raise InputError(f"{source}: made by a newer starcal (format {fmt!r}); this one "
                             f"reads {FORMAT!r}: upgrade starcal")
    if not isinstance(d, dict) or fmt != FORMAT:
        raise InputError(f"{source}: not a starcal calibration (expected \"format\": "
                         f"\"{FORMAT}\")")
    s = _section(d, "sensor", source, required=True)
    p = _section(d, "parameters", source, required=True)
    params: dict[str, float] = {}
    for k, v in p.items():
        params[k] = _number(v, f"parameters.{k}", source,
                            positive=k in _POSITIVE_PARAMETERS)
    cm = d.get("camera_model", DEFAULT_CAMERA_MODEL)
    if not isinstance(cm, str) or cm not in CAMERA_MODELS:
        raise InputError(f"{source}: camera_model {cm!r} is not a registered camera model "
                         f"({', '.join(CAMERA_MODELS)})")
    model = CAMERA_MODELS[cm]
    missing = [k for k in (_REQUIRED if cm == "brown" else model.names) if k not in params]
    per = d.get("fit", {}).get("per_session") if isinstance(d.get("fit"), dict) else None
    if missing and isinstance(per, list) and set(missing) <= set(per):
        raise InputError(f"{source}: {', '.join(missing)} differ(s) from session to session "
                         "(calibrate --per-session): the file holds no one camera; calibrate "
                         "without --per-session for one, or take a session's values from "
                         "its \"sessions\" block")
    if missing:
        raise InputError(f"{source}: parameters lack {', '.join(missing)}")
    pixel = _pair(s, "pixel_size_mm", source, lambda v, w: _number(v, w, source,
                                                                   positive=True))
    res = _pair(s, "resolution_px", source, lambda v, w: _whole(v, w, source))
    f_nominal = (_number(s["focal_length_nominal_mm"], "sensor.focal_length_nominal_mm",
                         source, positive=True)
                 if s.get("focal_length_nominal_mm") is not None else params["f"])
    try:
        sensor = Sensor(pixel, res, f_nominal)
    except InputError as e:  # a range the Sensor refuses (e.g. a 1-px detector)
        raise InputError(f"{source}: sensor: {e}") from None
    stderr: dict[str, float | None] = {}
    for k, v in _section(d, "stderr", source).items():
        if k not in params:
            raise InputError(f"{source}: stderr.{k}: no such parameter in \"parameters\"")
        stderr[k] = None if v is None else _number(v, f"stderr.{k}", source, nonneg=True)
    fit = _section(d, "fit", source)
    for k, kind in _FIT_TYPES.items():
        if fit.get(k) is not None:
            _check_fit_value(fit[k], k, kind, source)
    unknown = [k for k in params if k not in PARAMETER_NAMES and k not in model.names]
    extra = {k: v for k, v in d.items()
             if k not in ("format", "camera_model", "sensor", "parameters", "stderr", "fit")}
    if extra.get("pointing_uncertainty") is not None:
        extra["pointing_uncertainty"] = check_pointing(extra["pointing_uncertainty"], source)
    if extra.get("correction") is not None:
        from ..model.correction import Correction

        corr = Correction.from_json(extra["correction"], source)
        if corr.spline is not None and tuple(corr.spline.resolution) != tuple(res):
            raise InputError(f"{source}: correction.spline.resolution_px "
                             f"{list(corr.spline.resolution)} is not the sensor's {list(res)}")
    if unknown:
        extra.setdefault("unknown_parameters", unknown)
    return dict(sensor=sensor, parameters=params, stderr=stderr, fit=dict(fit), extra=extra,
                source=source, camera_model=cm)


#: Parameters that are lengths or scales: zero or negative is nonsense (f = -35 mm).
_POSITIVE_PARAMETERS = frozenset({"f", "Dx", "Dy"})

#: Types of the ``fit`` entries that code reads or MODEL.md §8 lists; each may also be null.
_FIT_TYPES = {"method": "str", "kind": "str", "rms_px": "nonneg", "n_points": "count", "converged": "bool",
              "rms_unflagged_px": "nonneg", "n_flagged": "count",
              "noise_px": "nonneg", "noise_per_frame_px": "nonneg", "sigma_px": "nonneg", "residual_scale": "nonneg",
              "n_free": "count", "seed": "count"}


def _type_name(v: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean",
            type(None): "null"}.get(type(v), type(v).__name__)


def _section(d: dict, key: str, source: str, required: bool = False) -> dict:
    # A section must be a JSON object; optional ones may be absent.
    if key not in d:
        if required:
            raise InputError(f"{source}: no \"{key}\" section")
        return {}
    v = d[key]
    if not isinstance(v, dict):
        raise InputError(f"{source}: \"{key}\" must be an object, got {_type_name(v)}")
    return v


def _number(v: Any, where: str, source: str, *, positive: bool = False,
            nonneg: bool = False) -> float:
    # JSON true/false are ints to Python: refuse them, or "f": true would be 1 mm.
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{source}: {where} must be a number, got {_type_name(v)} {v!r}")
    try:
        x = float(v)
    except OverflowError:  # an integer beyond float range
        x = math.inf
    if not math.isfinite(x):
        raise InputError(f"{source}: {where} is {v!r}, not a finite number")
    if positive and not x > 0:
        raise InputError(f"{source}: {where} must be > 0, got {v!r}")
    if nonneg and x < 0:
        raise InputError(f"{source}: {where} must be >= 0, got {v!r}")
    return x


def _whole(v: Any, where: str, source: str) -> int:
    # 1024.0 is a whole number; 1024.7 must not be truncated to 1024 without a word.
    if isinstance(v, float) and math.isfinite(v) and v.is_integer():
        return int(v)
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(f"{source}: {where} must be a whole number, got {v!r}")
    return v


def _pair(s: dict, key: str, source: str, item) -> tuple:
    where = f"sensor.{key}"
    if key not in s:
        raise InputError(f"{source}: {where} is missing")
    v = s[key]
    if not isinstance(v, list) or len(v) != 2:
        raise InputError(f"{source}: {where} must be a list of 2 numbers, got {v!r}")
    return tuple(item(x, f"{where}[{i}]") for i, x in enumerate(v))


def _check_fit_value(v: Any, key: str, kind: str, source: str) -> None:
    where = f"fit.{key}"
    if kind == "str":
        ok = isinstance(v, str)
    elif kind == "bool":
        ok = isinstance(v, bool)
    elif kind == "count":
        ok = isinstance(v, int) and not isinstance(v, bool) and v >= 0
    else:
        _number(v, where, source, nonneg=True)
        return
    if not ok:
        want = {"str": "a string", "bool": "true or false",
                "count": "a whole number >= 0"}[kind]
        raise InputError(f"{source}: {where} must be {want} or null, got {v!r}")


def _pointing_of(result) -> dict[str, Any] | None:
    # The map from the result's own covariance; none where the model cannot be inverted over
    # its detector (a wrecked fit: the diagnosis says why).
    from ..core.pointing import result_map

    try:
        return result_map(result).to_json()
    except (ValueError, np.linalg.LinAlgError):
        return None


def check_pointing(v: Any, source: str) -> dict[str, Any]:
    """The ``pointing_uncertainty`` object of a file, type-checked.

    ``x_px`` and ``y_px``: at least 2 finite, increasing numbers; ``absolute_arcsec`` and
    ``relative_arcsec``: one list per ``y_px`` of one number >= 0 (or null: undetermined) per
    ``x_px``.  Other keys are kept as they are.

    Raises
    ------
    InputError
        Naming ``source`` and the entry.
    """
    where = "pointing_uncertainty"
    if not isinstance(v, dict):
        raise InputError(f"{source}: \"{where}\" must be an object, got {_type_name(v)}")
    out = dict(v)
    axes = {}
    for k in ("x_px", "y_px"):
        a = v.get(k)
        if not isinstance(a, list) or len(a) < 2:
            raise InputError(f"{source}: {where}.{k} must be a list of at least 2 numbers, got "
                             f"{_type_name(a)}")
        vals = [_number(x, f"{where}.{k}[{i}]", source) for i, x in enumerate(a)]
        if any(b <= a_ for a_, b in zip(vals, vals[1:])):
            raise InputError(f"{source}: {where}.{k} must increase")
        axes[k] = out[k] = vals
    nx, ny = len(axes["x_px"]), len(axes["y_px"])
    for k in ("absolute_arcsec", "relative_arcsec"):
        rows = v.get(k)
        if not isinstance(rows, list) or len(rows) != ny:
            raise InputError(f"{source}: {where}.{k} must be a list of {ny} rows (one per "
                             f"y_px), got {_type_name(rows)}"
                             + (f" of {len(rows)}" if isinstance(rows, list) else ""))
        grid = []
        for i, row in enumerate(rows):
            if not isinstance(row, list) or len(row) != nx:
                raise InputError(f"{source}: {where}.{k}[{i}] must be a list of {nx} numbers "
                                 "(one per x_px)")
            grid.append([None if x is None else
                         _number(x, f"{where}.{k}[{i}][{j}]", source, nonneg=True)
                         for j, x in enumerate(row)])
        out[k] = grid
    return out


def jsonable(v: Any) -> Any:
    # JSON has no inf/NaN: an undetermined stderr is written as null.
    t = type(v)
    if t is float:
        return v if math.isfinite(v) else None
    if t is str or t is int or t is bool or v is None:
        return v
    if isinstance(v, np.ndarray):
        if v.ndim and v.dtype.kind in "fiub" and (v.dtype.kind != "f" or np.isfinite(v).all()):
            return v.tolist()  # Python floats, ints and bools already, nested lists
        return [jsonable(x) for x in v.tolist()]
    if isinstance(v, list):
        return [jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: jsonable(x) for k, x in v.items()}
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


__all__ = ["FORMAT", "check_pointing", "dumps", "encode_indented", "from_dict", "from_result", "jsonable", "load",
           "save", "to_dict"]
