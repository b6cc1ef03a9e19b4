"""Sensor description files (TOML): what is known about a sensor before calibrating it.

Layout (every key of ``[parameters]`` is optional; units are those of MODEL.md §4, angles in
rad)::

    [sensor]
    name = "ST-16 engineering model"      # optional, free text
    pixel_size_mm = 0.0055                # or [Dx, Dy]
    resolution_px = [1024, 1024]          # [width, height]
    focal_length_mm = 35.042              # nominal (design) focal length

    [parameters]
    free = ["f", "u0", "v0", "q1", "q2", "p1", "p2", "phi1", "phi2", "phi3"]

    [parameters.values]                   # start values; others: design values
    u0 = 511.5                            # (principal point at the centre, the rest 0)

    [parameters.bounds]                   # [lower, upper]; others: default bounds
    f = [33.0, 37.0]

The pixel size is set only in ``[sensor]`` (``Dx``, ``Dy`` in ``[parameters.values]`` would say
it twice).  Every mistake — TOML syntax, an unknown key (with the closest known one), a wrong
type, a non-finite number, bounds that are not ``lower < upper`` or that exclude the start
value — is one :class:`~starcal.errors.InputError` naming the file and the key.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass
from typing import Any

from ..errors import InputError
from ..model.parameters import (DEFAULT_FREE, INDEX, PARAMETER_NAMES, PIXEL_SIZE, Parameters,
                                default_bounds)
from ..model.sensor import Sensor
from .table import closest_name, read_text_file

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

_TOP = ("sensor", "parameters")
_SENSOR = ("name", "pixel_size_mm", "resolution_px", "focal_length_mm")
_SENSOR_REQUIRED = ("pixel_size_mm", "resolution_px", "focal_length_mm")
_PARAMS = ("free", "values", "bounds")


@dataclass(frozen=True)
class SensorDescription:
    """A parsed sensor description.

    Attributes
    ----------
    sensor : Sensor
    parameters : Parameters
        Start values, free flags and bounds for :func:`~starcal.lab.fit.calibrate`.
    name : str
    source : str
        The file it came from.
    """

    sensor: Sensor
    parameters: Parameters
    name: str = ""
    source: str = "<sensor>"


def read_sensor_toml(path: str | os.PathLike) -> SensorDescription:
    """Read a sensor description file; see the module docstring for the layout."""
    return parse_sensor_toml(read_text_file(path, "TOML file"), str(path))


def parse_sensor_toml(text: str, source: str = "<sensor.toml>") -> SensorDescription:
    """Parse the text of a sensor description file.

    Raises
    ------
    InputError
        Any mistake, naming ``source`` and the key.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{source}: not valid TOML ({e})") from None
    except RecursionError:
        raise InputError(f"{source}: not valid TOML (nested too deeply)") from None
    _known_keys(doc, _TOP, source, "")
    sec = _table(doc, "sensor", source, required=True)
    _known_keys(sec, _SENSOR, source, "sensor.")
    for k in _SENSOR_REQUIRED:
        if k not in sec:
            raise InputError(f"{source}: [sensor] lacks {k}")
    name = sec.get("name", "")
    if not isinstance(name, str):
        raise InputError(f"{source}: sensor.name must be a string")
    px = sec["pixel_size_mm"]
    if isinstance(px, list):
        if len(px) != 2:
            raise InputError(f"{source}: sensor.pixel_size_mm must be one number or [Dx, Dy]")
        dx, dy = (_number(v, f"sensor.pixel_size_mm[{i}]", source) for i, v in enumerate(px))
    else:
        dx = dy = _number(px, "sensor.pixel_size_mm", source)
    res = sec["resolution_px"]
    if not (isinstance(res, list) and len(res) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) for v in res)):
        raise InputError(f"{source}: sensor.resolution_px must be [width, height], two integers")
    f = _number(sec["focal_length_mm"], "sensor.focal_length_mm", source)
    try:
        sensor = Sensor((dx, dy), (res[0], res[1]), f)
    except InputError as e:
        raise InputError(f"{source}: [sensor]: {e}") from None

    par = _table(doc, "parameters", source, required=False)
    _known_keys(par, _PARAMS, source, "parameters.")
    free = par.get("free", list(DEFAULT_FREE))
    if not (isinstance(free, list) and all(isinstance(n, str) for n in free)):
        raise InputError(f"{source}: parameters.free must be a list of parameter names")
    for n in free:
        _name(n, source, "parameters.free")
    if len(set(free)) != len(free):
        dup = next(n for n in free if free.count(n) > 1)
        raise InputError(f"{source}: parameters.free names {dup!r} twice")
    if not free:
        raise InputError(f"{source}: parameters.free is empty: nothing to calibrate")
    values = _table(par, "values", source, required=False, prefix="parameters.")
    bounds = _table(par, "bounds", source, required=False, prefix="parameters.")

    start = Parameters.nominal(sensor)
    v = start.values.copy()
    lo, hi = default_bounds(sensor)
    for n, x in values.items():
        _name(n, source, "parameters.values")
        if n in PIXEL_SIZE:
            raise InputError(f"{source}: parameters.values.{n}: set the pixel size as "
                             "sensor.pixel_size_mm")
        v[INDEX[n]] = _number(x, f"parameters.values.{n}", source)
    given = set()
    for n, b in bounds.items():
        _name(n, source, "parameters.bounds")
        if not (isinstance(b, list) and len(b) == 2):
            raise InputError(f"{source}: parameters.bounds.{n} must be [lower, upper]")
        a, c = (_number(t, f"parameters.bounds.{n}", source) for t in b)
        if not a < c:
            raise InputError(f"{source}: parameters.bounds.{n} = [{a!r}, {c!r}]: lower must be "
                             "below upper")
        lo[INDEX[n]], hi[INDEX[n]] = a, c
        given.add(n)
    for n in PARAMETER_NAMES:
        i = INDEX[n]
        vi, li, hi_ = float(v[i]), float(lo[i]), float(hi[i])
        if not li <= vi <= hi_:
            where = ("parameters.bounds" if n in given else "the default bounds (set "
                     f"parameters.bounds.{n} to change them)")
            what = (f"parameters.values.{n} = {vi!r}" if n in values
                    else f"the design value of {n}, {vi!r},")
            raise InputError(f"{source}: {what} lies outside {where} [{li!r}, {hi_!r}]")
    params = Parameters(v, start.with_free(free).free, lo, hi)
    return SensorDescription(sensor, params, name, source)


def _table(doc: dict, key: str, source: str, *, required: bool, prefix: str = "") -> dict:
    t = doc.get(key)
    if t is None:
        if required:
            raise InputError(f"{source}: no [{prefix}{key}] table")
        return {}
    if not isinstance(t, dict):
        raise InputError(f"{source}: {prefix}{key} must be a table ([{prefix}{key}])")
    return t


def _unknown(name: str, known, what: str, show, listing: str) -> InputError:
    # "unknown key x (did you mean y?); expected ...": the closest known name as a hint.
    close = closest_name(name, known)
    return InputError(f"{what} {show(name)}" + (f" (did you mean {show(close)}?)" if close else "")
                      + f"; expected {listing}")


def _known_keys(t: dict, known: tuple[str, ...], source: str, prefix: str) -> None:
    for k in t:
        if k not in known:
            raise _unknown(k, known, f"{source}: unknown key", lambda n: prefix + n,
                           ", ".join(prefix + n for n in known))


def _name(n: str, source: str, where: str) -> None:
    if n not in INDEX:
        raise _unknown(n, PARAMETER_NAMES, f"{source}: {where}: unknown parameter", repr,
                       "one of " + ", ".join(PARAMETER_NAMES))


def _number(x: Any, key: str, source: str) -> float:
    # TOML booleans are not numbers, though Python's bool is an int.
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise InputError(f"{source}: {key} must be a number, got {type(x).__name__} {x!r}")
    try:
        v = float(x)
    except OverflowError:
        raise InputError(f"{source}: {key} = {x!r} is too large") from None
    if not math.isfinite(v):
        raise InputError(f"{source}: {key} = {x!r} is not a finite number")
    return v


__all__ = ["SensorDescription", "parse_sensor_toml", "read_sensor_toml"]
