"""Does the refraction the stars show match the weather's?  A wrong height or pressure, found.

With ``--site`` the refraction applied is ERFA's for the weather, whose pressure defaults to the
standard atmosphere's at the site's height: a height of 3000 m given for 10 m applies 40.3″
instead of 58.2″ (701 against 1012 hPa), and on 30 simulated ground images (25-70° altitude,
σ 0.1 px) moved f by 6.0 stderr with exit 0 and nothing said.

:func:`refraction_check` measures the refraction left over: each star further displaced towards
the zenith (ENU up, known exactly from the site) by ``atan(ΔR tan z)``, the model of
:mod:`.refraction` held at ``ΔR = −δ, 0, +δ`` (:data:`STEP_ARCSEC`), the intrinsics and
attitudes refitted by least squares over the stars the fit kept.  The sum of squares is a
parabola in ΔR (the displacement is linear in it); its minimum is ``ΔR̂`` and its curvature
``S''`` gives ``se = sqrt(2 σ̂² / S'')``, σ̂² = S(0) / (2 n − P) — a profile likelihood,
exact to the extent the model is linear over ±δ.  :func:`judge_weather` warns where
``|ΔR̂| / se`` exceeds the two-sided :data:`WEATHER_FALSE_ALARM` quantile (3.29), naming the
site's height, ``--pressure-hpa`` and ``--temperature-c``.  A warning, not a failure: the night's
weather differs from the standard atmosphere by a few per cent, which many images resolve
(and then the warning is true: give the weather).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..core.result import CalibrationResult
from ..metrics import ARCSEC_PER_RAD
from .apparent import standard_pressure_hpa
from .fit import fit_from_start
from .refraction import Refraction

#: Chance per calibration that the weather's refraction is called wrong where it is right.
WEATHER_FALSE_ALARM = 1e-3
#: The held residual refraction of the profile, arcsec (a third of the standard atmosphere's).
STEP_ARCSEC = 20.0


@dataclasses.dataclass(frozen=True)
class WeatherCheck:
    """:func:`refraction_check`'s answer: the residual refraction ``delta_arcsec`` ±
    ``stderr_arcsec`` beyond the weather's constant ``applied_arcsec``, and the bound on
    their ratio."""

    delta_arcsec: float
    stderr_arcsec: float
    applied_arcsec: float
    bound: float

    @property
    def z(self) -> float:
        return self.delta_arcsec / self.stderr_arcsec

    @property
    def fires(self) -> bool:
        return abs(self.z) > self.bound


def refraction_check(result: CalibrationResult, resolution: tuple[int, int]
                     ) -> WeatherCheck | None:
    """The profile of the module docstring; None where no refraction was applied from a site's
    weather, or too few stars are left."""
    from scipy.stats import norm

    m = result.data
    app = getattr(m, "apparent", None)
    if (result.details is None or app is None or app.frame != "enu"
            or "refraction" not in app.applied or app.refraction_arcsec is None):
        return None
    keep = np.flatnonzero(~np.asarray(result.flagged, dtype=bool))
    sub = m.subset(keep)
    names = result.parameters.names
    values = {n: float(result.params[n]) for n in names if n != "f"}
    f0 = float(result.params["f"])
    free = result.parameters.free_names
    R0 = result.details.attitudes[np.unique(m.image[keep])]
    dof = 2 * len(sub) - (len(free) + 3 * sub.n_images)
    if dof < 10:
        return None
    ssq = []
    for d in (-STEP_ARCSEC, 0.0, STEP_ARCSEC):
        # A held refraction towards ENU up (Dec 90 deg in the zenith's axes) adds ΔR tan z.
        ref = Refraction(d / ARCSEC_PER_RAD, [[0.0, math.pi / 2]],
                         np.zeros(sub.n_images, dtype=np.int64), free=False)
        fit = fit_from_start(sub, resolution, free, f0, R0, values=values,
                             refraction=ref, check=False, uncertainties=False,
                             camera_model=result.parameters.camera_model)
        ssq.append(2.0 * fit.cost)
    sm, s0, sp = ssq
    curv = (sm - 2.0 * s0 + sp) / STEP_ARCSEC ** 2
    if not curv > 0:
        return None
    delta = -(sp - sm) / (2.0 * STEP_ARCSEC) / curv
    se = math.sqrt(2.0 * (s0 / dof) / curv)
    return WeatherCheck(float(delta), float(se), float(app.refraction_arcsec),
                        float(norm.isf(WEATHER_FALSE_ALARM / 2)))


def judge_weather(result: CalibrationResult, resolution: tuple[int, int]) -> CalibrationResult:
    """``result`` with a warning naming the height and the weather options where
    :func:`refraction_check` fires; else unchanged (its success is left alone)."""
    d = result.diagnosis
    if d is None or not d.judged:
        return result
    chk = refraction_check(result, resolution)
    if chk is None or not chk.fires:
        return result
    app = result.data.apparent
    w, site = app.weather, app.site
    total = chk.applied_arcsec + chk.delta_arcsec
    text = (f"the stars show {'more' if chk.delta_arcsec > 0 else 'less'} refraction than the "
            f"weather applied: a refraction constant of {total:.1f} ± {chk.stderr_arcsec:.1f} "
            f"arcsec against {chk.applied_arcsec:.1f} ({w.pressure_hpa:.1f} hPa, "
            f"{w.temperature_c:g} C; {abs(chk.z):.1f} stderr, beyond {chk.bound:.2f} at a "
            f"false-alarm rate of {WEATHER_FALSE_ALARM:g}), which biases f; ")
    if math.isclose(w.pressure_hpa, standard_pressure_hpa(site.height_m), rel_tol=1e-12):
        text += (f"is the site's height {site.height_m:g} m right (--site LAT,LON,HEIGHT_M: the "
                 "default pressure is the standard atmosphere's there)?  Else give the night's "
                 "--pressure-hpa and --temperature-c")
    else:
        text += ("are --pressure-hpa and --temperature-c the night's (and the times UTC)?")
    return dataclasses.replace(result, warnings=tuple(result.warnings) + (text,))


__all__ = ["STEP_ARCSEC", "WEATHER_FALSE_ALARM", "WeatherCheck", "judge_weather",
           "refraction_check"]
