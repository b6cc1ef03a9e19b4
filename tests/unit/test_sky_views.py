"""Issue 21 at the library level: the per-image check of a sky fit (:mod:`starcal.sky.consistency`)
and one view under two names (:mod:`starcal.sky.views`), on simulated matches."""

from __future__ import annotations

from dataclasses import replace
from math import comb

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.sky import fit_sky, simulate_sky
from starcal.sky.consistency import flag_test, inconsistent_images, mirrored_images
from starcal.sky.data import SkyMatches
from starcal.sky.views import check_distinct_views, pixel_digest

RES = (1024, 768)
FREE = ("f", "u0", "v0", "q1")


@pytest.fixture(scope="module")
def sim():
    return simulate_sky(5, 24, 0.15, seed=7).matches


def _with_image(m: SkyMatches, k: int, x=None, y=None) -> SkyMatches:
    # The matches with image k's pixels replaced.
    sel = m.image == k
    xs, ys = m.x.copy(), m.y.copy()
    if x is not None:
        xs[sel] = x(m.x[sel])
    if y is not None:
        ys[sel] = y(m.y[sel])
    return replace(m, x=xs, y=ys)


def _repeat(m: SkyMatches, k: int, name: str, dra: float = 0.0) -> SkyMatches:
    # The matches with image k given again as image `name` (its RA moved by dra rad).
    sel = m.image == k
    cat = lambda a, b: np.concatenate([a, b])  # noqa: E731
    return SkyMatches(cat(m.image, np.full(sel.sum(), m.n_images)), m.names + (name,),
                      cat(m.x, m.x[sel]), cat(m.y, m.y[sel]), cat(m.ra, m.ra[sel] + dra),
                      cat(m.dec, m.dec[sel]), resolution_px=m.resolution_px, source="sim.csv")


def test_flag_test_is_fishers_exact_one_sided():
    image = np.repeat([0, 1], 4)
    flagged = np.array([1, 1, 1, 0, 0, 0, 0, 0], dtype=bool)
    n, f, p = flag_test(image, flagged, 2)
    assert list(n) == [4, 4] and list(f) == [3, 0]
    # P(3 or more of the 3 flags in image 0's 4 of 8 stars) = C(4,3) / C(8,3).
    assert p[0] == pytest.approx(comb(4, 3) / comb(8, 3)) and p[1] == 1.0


def test_an_honest_fit_keeps_every_image(sim):
    fit = fit_sky(sim, RES, FREE, loss="cauchy", seed=0)
    assert fit.success, fit.warnings
    assert len(inconsistent_images(fit)) == 0 and len(mirrored_images(fit, RES)[0]) == 0


def test_an_image_scaled_by_half_is_not_a_success(sim):
    # It was: the Cauchy loss flagged its stars and the fit converged on the others.
    m = _with_image(sim, 2, x=lambda x: 511.5 + (x - 511.5) / 2, y=lambda y: 383.5 + (y - 383.5) / 2)
    fit = fit_sky(m, RES, FREE, loss="cauchy", seed=0)
    assert list(inconsistent_images(fit)) == [2]
    assert not fit.success and fit.converged
    assert any(w.startswith(f"image {m.names[2]!r}: ") and "remove the image" in w
               for w in fit.warnings)


def test_one_mirrored_image_is_named(sim):
    m = _with_image(sim, 1, y=lambda y: 767 - y)
    fit = fit_sky(m, RES, FREE, loss="cauchy", seed=0)
    assert list(mirrored_images(fit, RES)[0]) == [1]
    assert not fit.success
    assert any(f"image {m.names[1]!r}" in w and "mirrored" in w for w in fit.warnings)


def test_distinct_views_pass(sim):
    check_distinct_views(sim, RES)


def test_an_image_repeated_is_refused(sim):
    with pytest.raises(InputError, match=r"^sim.csv: image 'again' and image .* hold the same "
                       r"24 stars at the same pixels"):
        check_distinct_views(_repeat(sim, 3, "again"), RES)


def test_the_same_boresight_is_refused(sim):
    # Catalogue places moved 5e-5 deg (other stars to the identity grid, same pointing within
    # 1e-4 deg).
    with pytest.raises(InputError, match="point the same way"):
        check_distinct_views(_repeat(sim, 3, "again", dra=np.radians(5e-5)), RES)


def test_pixel_digest_is_of_values_not_types():
    a = np.arange(12, dtype=np.uint16).reshape(3, 4)
    assert pixel_digest(a) == pixel_digest(a.astype(np.float64))
    assert pixel_digest(a) != pixel_digest(a.reshape(4, 3))
    assert pixel_digest(a) != pixel_digest(a[::-1])
