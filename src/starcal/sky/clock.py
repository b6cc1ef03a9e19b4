"""Were the images' times UTC?  A clock off by whole hours, found from the refraction it moves.

With ``--site`` each star's observed place (:mod:`.apparent`) depends on its image's time: the
sky turns by 15° an hour, which each image's attitude absorbs, and the altitudes change, which
changes the refraction across the field (tens of arcsec at 25-40° altitude), which no rotation
absorbs.  Times in local time given as UTC (a clock at UTC+2 written as UTC) put every image at
the wrong altitudes: on 30 simulated ground images the fit's RMS rose from 0.136 to 0.49 px and
two low images looked inconsistent ("remove the image"), where the cause is the clock.

:func:`judge_clock` asks whether every time shifted by the same whole number of hours (±1 to
±:data:`MAX_SHIFT_H`) fits the calibrated camera much better than the times as given.  For each
shift the stars' observed places are recomputed (one astropy transform for all shifts) and each
image's attitude is the best rotation (Kabsch) of them onto the directions the fitted camera
gives the measured pixels, over the stars the fit did not flag; ``S_h`` is the sum of squared
angles left.  The intrinsics stay those fitted at the stated times, which favours the stated
times, so the test is conservative.

The statistic is the likelihood ratio of the best shift against the stated times,
``T = (S_0 − S_h) / σ̂²`` with ``σ̂² = S_0 / d`` per axis, d = 2 n − 3 K (n stars, K images).
With correct times the shifted places differ from the true ones by a fixed pattern δ (the
refraction's change), so ``S_h − S_0 = |δ|² − 2 e·δ`` for the noise e, and
``T ~ N(−λ, 4 λ)`` with ``λ = |δ|² / σ²``: its chance to exceed c is at most ``Φ̄(√c)``
whatever δ (the worst case is λ = c).  So T is compared with ``c = Φ̄⁻¹(α)²``, α
:data:`CLOCK_FALSE_ALARM` over the 2 :data:`MAX_SHIFT_H` shifts (Bonferroni): c = 15.8.
(An F test of ``S_0 / S_h`` would take the sums as independent; they share the noise, and it
missed 6 of 10 simulated two-hour errors of 10 images × 20 stars that this test finds.)
Measured (fixed seeds, 52° N, 25–70° altitude, σ 0.1 px): the best shift was 0 in 20 of 20
data sets of correct times, with T = 0.  A shift that puts any kept star below the horizon is
impossible (the camera saw it) and not tried.

Fires only where refraction is applied (pressure > 0): without air a clock error moves the
places by the diurnal aberration alone (0.3″), which nothing here can see.  Time zones of half
or quarter hours are not tried.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..core.result import CalibrationResult
from ..model.cameras import get_camera_model
from ..model.rotations import batched_kabsch
from .apparent import observed_shifted

#: Chance per calibration that correct times are called a clock error.
CLOCK_FALSE_ALARM = 1e-3
#: Whole-hour shifts tried on either side (time zones run from UTC−12 to UTC+14).
MAX_SHIFT_H = 14


@dataclasses.dataclass(frozen=True)
class ClockCheck:
    """What :func:`clock_check` found.

    Attributes
    ----------
    shifts_h : ndarray of int, shape (H,)
        The shifts tried (0 first), h.
    sum_sq : ndarray, shape (H,)
        ``S_h``, rad² (inf where a kept star would be below the horizon).
    n_stars, n_images : int
        Stars (not flagged, unprojected) and images in the sums.
    bound : float
        The value :attr:`statistic` must exceed to call it a clock error.
    f_px : float
        The fitted focal length, px (angles to px for the messages).
    """

    shifts_h: np.ndarray
    sum_sq: np.ndarray
    n_stars: int
    n_images: int
    bound: float
    f_px: float

    @property
    def best(self) -> int:
        """The shift of the smallest ``S_h``, h."""
        return int(self.shifts_h[int(np.argmin(self.sum_sq))])

    @property
    def ratio(self) -> float:
        """``S_0 / min_h S_h``."""
        return float(self.sum_sq[0] / np.min(self.sum_sq))

    @property
    def dof(self) -> int:
        """Degrees of freedom of the sums: 2 n − 3 K."""
        return 2 * self.n_stars - 3 * self.n_images

    @property
    def statistic(self) -> float:
        """``T = d (S_0 − min S_h) / S_0`` (module docstring)."""
        return float(self.dof * (self.sum_sq[0] - np.min(self.sum_sq)) / self.sum_sq[0])

    @property
    def fires(self) -> bool:
        return self.best != 0 and self.statistic > self.bound

    def rms_px(self, shift_h: int) -> float:
        """RMS angle left at ``shift_h``, in px of the fitted f."""
        k = int(np.flatnonzero(self.shifts_h == shift_h)[0])
        return math.sqrt(self.sum_sq[k] / self.n_stars) * self.f_px


def clock_check(result: CalibrationResult) -> ClockCheck | None:
    """The test of the module docstring on a sky fit whose attitudes map the observed ENU
    frame; None where it does not apply (no site, no refraction, too few stars)."""
    from scipy.stats import norm

    m = result.data
    app = getattr(m, "apparent", None)
    if (result.details is None or app is None or app.frame != "enu" or app.weather is None
            or not app.weather.pressure_hpa > 0 or m.time_utc is None):
        return None
    model = get_camera_model(result.parameters.camera_model)
    theta = np.array([result.params[n] for n in model.names], dtype=float)
    V, ok = model.unproject(np.column_stack([m.x, m.y]), theta)
    keep = ~np.asarray(result.flagged, dtype=bool) & ok
    idx = np.flatnonzero(keep)
    # Images renumbered over the kept stars (an image without kept stars drops out).
    used, img = np.unique(m.image[idx], return_inverse=True)
    K, n = used.size, idx.size
    dof = 2 * n - 3 * K
    if K == 0 or dof < 10:
        return None
    shifts = np.concatenate([[0], np.arange(1, MAX_SHIFT_H + 1), -np.arange(1, MAX_SHIFT_H + 1)])
    enu, alt = observed_shifted(m.ra[idx], m.dec[idx], m.time_utc, m.image[idx], app.site,
                                app.weather, shifts * 3600.0)
    c = V[idx]
    S = np.full(shifts.size, np.inf)
    for h in range(shifts.size):
        if h and not np.all(alt[h] > 0):
            continue
        R = batched_kabsch(enu[h], c, img, K)
        e = c - np.einsum("nij,nj->ni", R[img], enu[h])
        S[h] = float(np.sum(e * e))
    bound = float(norm.isf(CLOCK_FALSE_ALARM / (shifts.size - 1)) ** 2)
    return ClockCheck(shifts, S, n, K, bound, float(result.params["f"]))


def judge_clock(result: CalibrationResult) -> CalibrationResult:
    """``result`` made not believable (status 7, as the runner marks a failed diagnosis), with
    the clock named first among its causes, where :func:`clock_check` fires; else unchanged."""
    d = result.diagnosis
    if d is None or not d.judged:
        return result
    chk = clock_check(result)
    if chk is None or not chk.fires:
        return result
    h = chk.best
    zone = f"UTC{-h:+d}"
    first = result.data.time_utc[0].replace(".000000", "")
    cause = (f"the images' times look like local time, not UTC: every time {abs(h)} h "
             f"{'earlier' if h < 0 else 'later'} fits the calibrated camera with RMS "
             f"{chk.rms_px(h):.3g} px against {chk.rms_px(0):.3g} px as given (per-image "
             f"attitudes over {chk.n_stars} stars: likelihood ratio {chk.statistic:.3g} against "
             f"a bound of {chk.bound:.3g} at a false-alarm rate of {CLOCK_FALSE_ALARM:g}); a "
             f"clock at {zone} written as UTC?  Give the time_utc "
             f"column in UTC, or with its offset (e.g. {first}{-h:+03d}:00, which is "
             "converted), and calibrate again")
    diag = dataclasses.replace(d, causes=(cause,) + tuple(d.causes))
    failed = result.success
    if failed:
        message = f"{result.message}; but {cause}"
    elif result.status == 7 and "; but " in result.message:
        # Already not believable (an image that does not fit, say): the clock first, the cause.
        message = result.message.replace("; but ", f"; but {cause}; and ", 1)
    else:
        message = result.message
    return dataclasses.replace(
        result, diagnosis=diag, success=False, status=7 if failed else result.status,
        message=message, warnings=(cause,) + tuple(result.warnings))


__all__ = ["CLOCK_FALSE_ALARM", "ClockCheck", "MAX_SHIFT_H", "clock_check", "judge_clock"]
