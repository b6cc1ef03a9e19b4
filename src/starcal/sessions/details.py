"""The sessions' own part of a calibration result, and how it shows itself.

:class:`SessionsDetails` implements :class:`starcal.core.details.Details`: the calibration
JSON's ``sessions`` and ``thermal`` blocks, the summary's "in 5 sessions", and the report's
sessions table; the writers above never name sessions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from ..core.details import Figure, Section
from .data import thermal_name

Array = NDArray[np.float64]


def thermal_shift_px(result, name: str, n: int = 17) -> float:
    """The largest pixel shift over the detector when the thermal parameter ``name`` moves by
    its first-order coefficient (one deg C from ``T0``), the rest held: px per deg C.

    The same directions (of an ``n × n`` grid of pixels at ``T0``) projected again with
    ``name`` moved.
    """
    p0 = result.parameters
    p1 = p0.replace(**{name: p0[name] + result.params[thermal_name(name, 1)]})
    w, h = result.sensor.resolution_px
    gx, gy = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    V, ok = p0.unproject(gx.ravel(), gy.ravel())
    x1, y1 = p1.project(V[ok])
    return float(np.max(np.hypot(x1 - gx.ravel()[ok], y1 - gy.ravel()[ok])))


def breakdown(result, camera: str, nuisance: str) -> str:
    """``"7 shared + 2 thermal + 15 per session"``: how a sessions fit's free parameters split
    (``camera`` and ``nuisance`` name the first and last parts)."""
    n_cam = result.parameters.n_free
    n_th = len(result.free_names) - n_cam
    return (f"{n_cam} {camera} + " + (f"{n_th} thermal + " if n_th else "")
            + f"{result.n_free - len(result.free_names)} {nuisance}")


def thermal_curve(result, name: str, n: int = 50, details: Any = None
                  ) -> tuple[Array, Array, Array]:
    """The joint fit's ``p(T)`` of thermal parameter ``name`` on ``n`` temperatures over the
    sessions' span and its standard error there (from the covariance of ``p(T0)`` and its
    coefficients), each shape (n,); ``details`` the SessionsDetails (default the result's)."""
    d = result.details if details is None else details
    T = np.array([t for t in d.temperatures_c if t is not None], dtype=float)
    tg = np.linspace(T.min(), T.max(), n) if T.size else np.zeros(0)
    dT = tg - d.reference_temperature_c
    deg = d.thermal[name]
    keys = [name] + [thermal_name(name, k) for k in range(1, deg + 1)]
    names = list(result.free_names)
    idx = [names.index(k) for k in keys]
    A = np.stack([dT ** k for k in range(deg + 1)], axis=1)  # (n, deg + 1)
    coef = np.array([result.params[k] for k in keys])
    C = np.asarray(result.covariance)[np.ix_(idx, idx)]
    with np.errstate(invalid="ignore"):
        sd = np.sqrt(np.einsum("ij,jk,ik->i", A, C, A))
    return tg, A @ coef, sd


def each_alone(fit_one, sessions, names) -> dict[str, tuple[tuple, tuple]]:
    """:attr:`SessionsDetails.session_values`: each of ``names`` (value, stderr) of every
    session fitted alone by ``fit_one(session)``; NaN for a session too small to calibrate
    alone (its :class:`~starcal.errors.InputError`), which leaves its point off the figure."""
    from ..errors import InputError

    fits = []
    for s in sessions:
        try:
            fits.append(fit_one(s))
        except InputError:
            fits.append(None)
    nan = float("nan")
    return {n: (tuple(nan if r is None else float(r.params[n]) for r in fits),
                tuple(nan if r is None else float(r.stderr.get(n, nan)) for r in fits))
            for n in names}


@dataclass(frozen=True)
class SessionsDetails:
    """What a sessions fit found beyond the shared camera.

    Attributes
    ----------
    names : tuple of str, shape (S,)
    temperatures_c : tuple of float or None, shape (S,)
    points : ndarray of int, shape (S,)
    rms_px : ndarray, shape (S,)
        Each session's reprojection RMS, px.
    block_names : tuple of str, shape (m,)
        The parameters fitted per session (the installation angles, and ``per_session``).
    blocks : ndarray, shape (S, m)
        Their values in each session (rad for the angles; the camera's units otherwise).
    block_stderr : ndarray, shape (S, m)
    reference_temperature_c : float or None
        ``T0`` of the thermal polynomials.
    thermal : mapping of str -> int
        The degree of each thermal parameter.
    per_session : tuple of str
        The camera parameters fitted per session.
    held_out_rms_px : ndarray, shape (S,), or None
        Each session predicted from the others (:func:`starcal.sessions.fit.
        leave_one_session_out`), where computed.
    session_values : mapping of str -> (tuple, tuple)
        Each thermal parameter of every session calibrated alone (values and stderr, shape
        (S,) each), for the report's figure; empty where not computed.
    declarations : tuple of dict
        Where the declarations were chosen (:func:`starcal.sessions.select.
        select_declarations`): one entry per candidate (``parameter``, ``option``, ``n_free``,
        ``rms_px``, ``held_out_rms_px``, ``bic``, ``chosen``).
    """

    names: tuple[str, ...]
    temperatures_c: tuple[float | None, ...]
    points: np.ndarray
    rms_px: Array
    block_names: tuple[str, ...]
    blocks: Array
    block_stderr: Array
    reference_temperature_c: float | None = None
    thermal: Mapping[str, int] = field(default_factory=dict)
    per_session: tuple[str, ...] = ()
    held_out_rms_px: Array | None = None
    declarations: tuple[dict, ...] = ()
    session_values: Mapping[str, tuple[tuple, tuple]] = field(default_factory=dict)

    # -- starcal.core.details.Details -------------------------------------------------------
    def where(self) -> str:
        return f"in {len(self.names)} sessions"

    def parameter_breakdown(self, result) -> str:
        return breakdown(result, "shared", "per session")

    def residual_title(self) -> str:
        return ", all sessions"

    def thermal_json(self, result) -> dict[str, Any] | None:
        """``{"reference_temperature_c", "coefficients": {name: [c1, ...]}, "stderr": ...,
        "units"}``; None without thermal parameters."""
        if not self.thermal:
            return None
        coef, sd, units, shift = {}, {}, {}, {}
        for n, deg in self.thermal.items():
            keys = [thermal_name(n, d) for d in range(1, deg + 1)]
            coef[n] = [result.params[k] for k in keys]
            sd[n] = [result.stderr.get(k, math.nan) for k in keys]
            units[n] = [result.units[k] for k in keys]
            shift[n] = thermal_shift_px(result, n)
        temps = [t for t in self.temperatures_c if t is not None]
        return {"reference_temperature_c": self.reference_temperature_c,
                "temperature_range_c": [min(temps), max(temps)],
                "model": "p(T) = p(T0) + c1 (T - T0) + c2 (T - T0)^2 + ...; parameters give "
                         "p(T0)",
                "coefficients": coef, "stderr": sd, "units": units,
                "max_shift_px_per_degC": shift}

    def session_rows(self) -> list[dict[str, Any]]:
        """One entry per session: name, temperature, points, RMS, held-out RMS, mounting."""
        out = []
        for k, name in enumerate(self.names):
            out.append({"name": name, "temperature_c": self.temperatures_c[k],
                        "n_points": int(self.points[k]), "rms_px": float(self.rms_px[k]),
                        "held_out_rms_px": (None if self.held_out_rms_px is None
                                            else float(self.held_out_rms_px[k])),
                        "parameters": dict(zip(self.block_names, map(float, self.blocks[k]))),
                        "stderr": dict(zip(self.block_names, map(float, self.block_stderr[k])))})
        return out

    def json_entries(self, result, cv) -> tuple[dict[str, Any], dict[str, Any]]:
        top: dict[str, Any] = {"sessions": self.session_rows()}
        thermal = self.thermal_json(result)
        if thermal is not None:
            top["thermal"] = thermal
        if self.declarations:
            top["declaration_selection"] = {
                "rule": "leave-one-session-out: a richer option is kept where the paired "
                        "difference of the held-out squared errors is below -2 standard errors",
                "candidates": [dict(c) for c in self.declarations]}
        return {"n_sessions": len(self.names), "per_session": list(self.per_session)}, top

    def report_sections(self, result, cv) -> list[Section]:
        def fmt(v, spec=".4f"):
            return "—" if v is None or not math.isfinite(v) else format(v, spec)

        head = ("session", "T deg C", "positions", "RMS px", "held-out px",
                *(f"{n}" for n in self.block_names))
        rows = tuple(
            (name, fmt(self.temperatures_c[k], ".2f"), str(int(self.points[k])),
             fmt(float(self.rms_px[k])),
             fmt(None if self.held_out_rms_px is None else float(self.held_out_rms_px[k])),
             *(f"{self.blocks[k, j]:.6g} ± {self.block_stderr[k, j]:.2g}"
               for j in range(len(self.block_names))))
            for k, name in enumerate(self.names))
        paras = ()
        if self.thermal:
            bits = [f"{thermal_name(n, d)} = {result.params[thermal_name(n, d)]:.6g} ± "
                    f"{result.stderr.get(thermal_name(n, d), math.nan):.2g} "
                    f"{result.units[thermal_name(n, d)]}"
                    for n, deg in self.thermal.items() for d in range(1, deg + 1)]
            paras = (f"Thermal model p(T) = p(T0) + c1 (T − T0) + ... at T0 = "
                     f"{self.reference_temperature_c:.2f} deg C: " + "; ".join(bits) + ".",)
        figs = ()
        if self.thermal and self.session_values and all(
                t is not None for t in self.temperatures_c):
            figs = (Figure("thermal_curves", {
                "temperatures_c": list(self.temperatures_c),
                "session_values": dict(self.session_values),
                "curves": {n: thermal_curve(result, n, details=self) for n in self.thermal},
                "units": {n: result.units[n] for n in self.thermal}},
                element_id="thermal-curves",
                alt="each thermal parameter against temperature"),)
        out = [Section("Sessions", paras, head, rows, table_id="sessions", figures=figs)]
        if self.declarations:
            out.append(Section(
                "How each parameter varies",
                ("Each parameter shared, linear in temperature or per session, chosen by how "
                 "well the other sessions predict a session held out.",),
                ("parameter", "option", "free", "RMS px", "held-out px", "BIC", "chosen"),
                tuple((c["parameter"], c["option"], str(c["n_free"]), fmt(c["rms_px"], ".5f"),
                       fmt(c["held_out_rms_px"], ".5f"), fmt(c["bic"], ".1f"),
                       "yes" if c["chosen"] else "") for c in self.declarations),
                table_id="declarations"))
        return out


@dataclass(frozen=True)
class SkySessionsDetails:
    """Night-sky sessions' part of a result: every image's (:attr:`sky`, a
    :class:`~starcal.sky.details.SkyDetails` over all sessions, whose attributes this one
    also answers) and each session's (:attr:`sessions`).

    Attributes
    ----------
    sky : SkyDetails
    sessions : SessionsDetails
    images_per_session : tuple of int
    """

    sky: Any
    sessions: SessionsDetails
    images_per_session: tuple[int, ...] = ()

    def __getattr__(self, name: str):
        # Code that reads a sky result's attitudes, image names, ... reads them here too.
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.sky, name)

    def where(self) -> str:
        return f"in {len(self.sky.image_names)} images of {len(self.sessions.names)} sessions"

    def parameter_breakdown(self, result) -> str:
        return breakdown(result, "intrinsic", "attitude")

    def residual_title(self) -> str:
        return ", all images"

    def json_entries(self, result, cv) -> tuple[dict[str, Any], dict[str, Any]]:
        fit, top = self.sky.json_entries(result, cv)
        f2, t2 = self.sessions.json_entries(result, cv)
        rows = t2["sessions"]
        for r, k in zip(rows, self.images_per_session):
            r["n_images"] = int(k)
            del r["parameters"], r["stderr"]
        return {**fit, **{k: v for k, v in f2.items() if k != "per_session"}}, {**top, **t2}

    def report_sections(self, result, cv) -> list[Section]:
        return self.sky.report_sections(result, cv) + self.sessions.report_sections(result, cv)


__all__ = ["SessionsDetails", "SkySessionsDetails", "each_alone", "thermal_curve",
           "thermal_shift_px"]
