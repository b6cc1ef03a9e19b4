"""Does every image fit the camera the others agree on?  The per-image check of a sky fit.

The runner's diagnosis (:mod:`starcal.core.diagnosis`) judges the residuals of the stars a
robust fit keeps.  One image that does not fit the shared intrinsics at all (its pixels scaled,
written bottom-up, another camera's) has nearly all its stars flagged, so its residuals leave
that judgement, the fit converges on the other images and the image keeps an attitude the data
never measured.  :func:`judge_images` asks of each image:

1. **Are most of its stars flagged, far more than chance allows?**  With ``F_k`` of its ``n_k``
   stars flagged and ``F`` of all ``N``, Fisher's exact test (one-sided, hypergeometric) gives
   the chance that images sharing one flag rate put ``F_k`` or more of the flags in image ``k``;
   below :data:`IMAGE_FALSE_ALARM` / K (Bonferroni over the K images: a false alarm rate of
   10⁻³ per calibration whatever the flag rate) the image's stars are not drawn from the
   others'.  The test alone would also fire on an honest image with many mismatches (a dense
   field), whose attitude its remaining stars still fix; so the image must also have a majority
   of its stars flagged: beyond half, a robust fit's breakdown point, the stars it kept are a
   minority and no longer measure its attitude.
2. **Is it mirrored?**  A mirror leaves star-pair angles alone, so the fitted f holds; where the
   image's stars, rows flipped, fit a pinhole :data:`MIRROR_FACTOR` times better, it is named.
   (:meth:`~starcal.sky.problem.SkyProblem.likely_causes` says so only where every image is.)

Either makes the fit not believable (the CLI exits 3) with one cause per image naming it and
what to do: remove it (or flip it) and calibrate again.  Dropping it silently instead would
change the data behind the user's back; a refit without it is one command away.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..core.result import CalibrationResult
from ..model.rotations import batched_kabsch
from .pinhole import focal_from_pairs, pinhole_directions

#: Chance per calibration that images of one flag rate fail check 1 (the diagnosis's rate).
IMAGE_FALSE_ALARM = 1e-3
#: A mirrored image fits a pinhole this many times better with its rows flipped (the factor of
#: the all-images test in SkyProblem.likely_causes).
MIRROR_FACTOR = 5.0
#: Causes listed one by one at most; the rest are counted.
MAX_LISTED = 5


def flag_test(image, flagged, n_images: int):
    """Check 1's numbers: per image the stars, the flagged ones, and Fisher's exact one-sided
    chance of that many flags or more in an image of that size.

    Parameters
    ----------
    image : ndarray of int, shape (N,)
        Each star's image.
    flagged : ndarray of bool, shape (N,)
    n_images : int

    Returns
    -------
    n, f : ndarray of int, shape (K,)
    p : ndarray, shape (K,)
        One-sided p-value of each image's flag count (1 where it has none).
    """
    from scipy.stats import hypergeom

    image, flagged = np.asarray(image), np.asarray(flagged, dtype=bool)
    n = np.bincount(image, minlength=n_images)
    f = np.bincount(image[flagged], minlength=n_images)
    p = np.ones(n_images)
    some = np.flatnonzero(f > 0)  # (only these: the tail of 10,000 images took 0.4 s)
    p[some] = hypergeom.sf(f[some] - 1, len(flagged), int(flagged.sum()), n[some])
    return n, f, p


def inconsistent_images(result: CalibrationResult) -> np.ndarray:
    """Indices of the images check 1 finds inconsistent (module docstring)."""
    m = result.data
    return _inconsistent(*flag_test(m.image, result.flagged, m.n_images))


def _inconsistent(n, f, p) -> np.ndarray:
    # Check 1 of flag_test's numbers.
    return np.flatnonzero((2 * f > n) & (p * len(n) < IMAGE_FALSE_ALARM))


def mirrored_images(result: CalibrationResult, resolution: tuple[int, int]
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the images whose stars fit a pinhole of the fitted f :data:`MIRROR_FACTOR`
    times better with their rows flipped (about the centre of a ``resolution`` detector), and
    that factor for every image."""

    m = result.data
    w, h = resolution
    centre = ((w - 1) / 2.0, (h - 1) / 2.0)
    f = float(result.params["f"])
    s, K = m.directions, m.n_images
    err2 = {}
    for flip in (False, True):
        xy = np.column_stack([m.x, (h - 1) - m.y if flip else m.y])
        c = pinhole_directions(xy, f, centre)
        R = batched_kabsch(s, c, m.image, K)
        e = np.linalg.norm(c - np.einsum("nij,nj->ni", R[m.image], s), axis=1)
        err2[flip] = np.bincount(m.image, e ** 2, K)
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.sqrt(err2[False] / err2[True])
    return np.flatnonzero(factor > MIRROR_FACTOR), factor


def judge_images(result: CalibrationResult, resolution: tuple[int, int]) -> CalibrationResult:
    """``result`` with a cause per image that fails a check of the module docstring (then not a
    success: status 7, as the runner marks a failed diagnosis); unchanged where none fails or the
    fit did not converge (its residuals are not judged)."""
    d = result.diagnosis
    if result.details is None or d is None or not d.judged or result.data.n_images < 2:
        return result
    m = result.data
    names = m.names
    causes = []
    n, f, p = flag_test(m.image, result.flagged, m.n_images)
    bad = _inconsistent(n, f, p)
    mirrored, factor = mirrored_images(result, resolution)
    med = float(np.median(result.details.image_rms_px[np.setdiff1d(np.arange(m.n_images), bad)])) \
        if len(bad) < m.n_images else math.nan
    for k in bad:
        mirror = (f"; it looks mirrored: with its rows flipped its stars fit a pinhole "
                  f"{factor[k]:.0f} times better (rows bottom-up, as FITS stores them?)"
                  if k in mirrored else "")
        causes.append(
            f"image {names[k]!r}: {f[k]} of its {n[k]} stars are flagged (the other images "
            f"{int(f.sum() - f[k])} of {int(n.sum() - n[k])}; chance {p[k]:.1g}, Fisher's "
            f"exact test at a false-alarm rate of {IMAGE_FALSE_ALARM:g} per calibration), its "
            f"RMS {result.details.image_rms_px[k]:.4g} px against the others' median {med:.4g} px: "
            "its stars do not fit the camera the other images agree on, so its attitude means "
            f"nothing{mirror}; remove the image (or fix it) and calibrate again")
    for k in np.setdiff1d(mirrored, bad):
        causes.append(f"image {names[k]!r} looks mirrored: with its rows flipped its stars fit a "
                      f"pinhole {factor[k]:.0f} times better (rows bottom-up, as FITS stores "
                      "them?); flip the image's y axis (y the row from the top) or remove it")
    if not causes:
        return result
    if len(causes) > MAX_LISTED:
        causes = causes[:MAX_LISTED] + [f"... and {len(causes) - MAX_LISTED} more image(s) "
                                        "fail the same checks"]
    diag = dataclasses.replace(d, causes=d.causes + tuple(causes))
    failed = result.success
    return dataclasses.replace(
        result, diagnosis=diag, success=False, status=7 if failed else result.status,
        message=f"{result.message}; but {causes[0]}" if failed else result.message,
        warnings=tuple(result.warnings) + tuple(causes))


__all__ = ["IMAGE_FALSE_ALARM", "MIRROR_FACTOR", "flag_test", "inconsistent_images",
           "judge_images", "mirrored_images"]
