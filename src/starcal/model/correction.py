"""A correction on top of any camera model: a smooth surface over the detector and the
centroid's S-curve, both in pixels.

Where it acts.  The camera model maps a direction ``V`` to its *ideal* pixel ``p = P(V; θ)``.
The optics move the star by a smooth field the model cannot express, to ``q = p + s(p)``
(:class:`SplineSurface`, the low spatial frequency error), and the centroid of the star's
image at ``q`` comes out at ``m = q + c(q)`` (:class:`SCurveCorrection`, the high spatial
frequency error, ``c = A sin(2π φ)`` per axis, φ = q mod 1, 0 at a pixel's centre as
MODEL.md §8 puts pixel centres on whole numbers).  So

- direction → pixel: ``m = forward(P(V; θ))`` (project, then add the field, then the S-curve);
- pixel → direction: ``V = P⁻¹(inverse(m); θ)`` (remove the S-curve, then the field, by
  Newton's method on each; then the camera model's unproject).

Both are exact inverses of each other (to 1e-12 px) where the correction is one-to-one: the
S-curve needs ``2π |A| < 1`` and the surface a gradient well below 1 (both checked).

The surface is a uniform cubic B-spline tensor grid of ``nx`` × ``ny`` control points (at
least 4 × 4) spanning the detector from -0.5 to W - 0.5 (and H), each control point two
coefficients (dx, dy) in px; outside the detector the end spans' cubics continue.  Its value
is linear in the coefficients: ``s(p) = B(p) c`` (:meth:`SplineSurface.basis`), which is what
a fit (:mod:`starcal.core.correction`) uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError

Array = NDArray[np.float64]

#: Kinds a correction can be (the calibration JSON's ``"correction": {"kind": ...}``).
KINDS = ("spline", "s-curve", "spline+s-curve")
#: Newton steps of the inverse, and its tolerance, px.
_NEWTON_STEPS = 50
_TOL_PX = 1e-13


def _cubic_weights(s: Array) -> tuple[Array, Array]:
    """The four uniform cubic B-spline weights (..., 4) at local coordinates s in [0, 1) and
    their derivatives by s."""
    s2, s3 = s * s, s * s * s
    w = np.stack([(1 - s) ** 3, 3 * s3 - 6 * s2 + 4, -3 * s3 + 3 * s2 + 3 * s + 1, s3],
                 axis=-1) / 6.0
    d = np.stack([-3 * (1 - s) ** 2, 9 * s2 - 12 * s, -9 * s2 + 6 * s + 3, 3 * s2],
                 axis=-1) / 6.0
    return w, d


@dataclass(frozen=True)
class SplineSurface:
    """A smooth displacement field over the detector: a cubic B-spline tensor grid.

    Attributes
    ----------
    resolution : (int, int)
        Detector (width, height), px.
    coefficients : ndarray, shape (ny, nx, 2)
        Control points' (dx, dy), px.
    """

    resolution: tuple[int, int]
    coefficients: Array

    def __post_init__(self) -> None:
        c = np.asarray(self.coefficients, dtype=float)
        if c.ndim != 3 or c.shape[2] != 2 or c.shape[0] < 4 or c.shape[1] < 4:
            raise InputError(f"a spline surface needs (ny, nx, 2) coefficients with nx, ny >= "
                             f"4, got shape {c.shape}")
        if not np.isfinite(c).all():
            raise InputError("a spline surface's coefficients must be finite")
        object.__setattr__(self, "coefficients", c)
        object.__setattr__(self, "resolution", (int(self.resolution[0]),
                                                int(self.resolution[1])))

    @property
    def grid(self) -> tuple[int, int]:
        """(nx, ny) control points."""
        return self.coefficients.shape[1], self.coefficients.shape[0]

    @staticmethod
    def _axis(v: Array, n: int, size: int) -> tuple[NDArray[np.int64], Array, Array, float]:
        # Span index (first of its 4 control points), weights, d(weights)/dv, spans per px.
        per_px = (n - 3) / float(size)
        t = (v + 0.5) * per_px
        i = np.clip(np.floor(t), 0, n - 4).astype(np.int64)
        w, d = _cubic_weights(t - i)
        return i, w, d, per_px

    @staticmethod
    def basis_of(xy: ArrayLike, grid: tuple[int, int], resolution: tuple[int, int]) -> Array:
        """``B`` (N, nx·ny): the surface's value at pixels ``xy`` (N, 2) is ``B @ c`` with
        ``c`` (nx·ny, 2) the coefficients in row-major (y, x) order; the Jacobian of the value
        with respect to the coefficients (the same for dx and dy)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        nx, ny = grid
        ix, wx, _, _ = SplineSurface._axis(xy[:, 0], nx, resolution[0])
        iy, wy, _, _ = SplineSurface._axis(xy[:, 1], ny, resolution[1])
        B = np.zeros((len(xy), ny * nx))
        rows = np.arange(len(xy))
        for a in range(4):
            for b in range(4):
                np.add.at(B, (rows, (iy + a) * nx + ix + b), wy[:, a] * wx[:, b])
        return B

    def basis(self, xy: ArrayLike) -> Array:
        """:meth:`basis_of` with this surface's grid."""
        return self.basis_of(xy, self.grid, self.resolution)

    def value_and_gradient(self, xy: ArrayLike) -> tuple[Array, Array]:
        """The displacement (..., 2) px at pixels ``xy`` (..., 2) and its gradient
        ``∂s/∂(x, y)`` (..., 2, 2), dimensionless."""
        xy = np.asarray(xy, dtype=float)
        shape = xy.shape[:-1]
        p = xy.reshape(-1, 2)
        nx, ny = self.grid
        ix, wx, dx, sx = self._axis(p[:, 0], nx, self.resolution[0])
        iy, wy, dy, sy = self._axis(p[:, 1], ny, self.resolution[1])
        c = self.coefficients
        val = np.zeros((len(p), 2))
        gx = np.zeros((len(p), 2))
        gy = np.zeros((len(p), 2))
        for a in range(4):
            for b in range(4):
                cc = c[iy + a, ix + b]  # (N, 2)
                val += (wy[:, a] * wx[:, b])[:, None] * cc
                gx += (wy[:, a] * dx[:, b] * sx)[:, None] * cc
                gy += (dy[:, a] * wx[:, b] * sy)[:, None] * cc
        grad = np.stack([gx, gy], axis=-1)  # [..., component, d/dx or d/dy]
        return val.reshape(shape + (2,)), grad.reshape(shape + (2, 2))

    def value(self, xy: ArrayLike) -> Array:
        """The displacement (..., 2) px at pixels ``xy`` (..., 2)."""
        return self.value_and_gradient(xy)[0]

    def max_gradient(self) -> float:
        """The largest |∂s/∂x| entry over a grid on the detector (one-to-one needs << 1)."""
        W, H = self.resolution
        g = np.stack(np.meshgrid(np.linspace(-0.5, W - 0.5, 41),
                                 np.linspace(-0.5, H - 0.5, 41)), -1).reshape(-1, 2)
        return float(np.max(np.abs(self.value_and_gradient(g)[1])))

    def rms_px(self) -> float:
        """RMS of the displacement over the detector (both axes together, MODEL.md §5)."""
        W, H = self.resolution
        g = np.stack(np.meshgrid(np.linspace(-0.5, W - 0.5, 101),
                                 np.linspace(-0.5, H - 0.5, 101)), -1).reshape(-1, 2)
        v = self.value(g)
        return float(np.sqrt(np.mean(np.sum(v * v, axis=1))))


@dataclass(frozen=True)
class SCurveCorrection:
    """The centroid's S-curve ``δ = A sin(2π φ)`` per axis, φ = position mod 1.

    Attributes
    ----------
    amplitude_px : (float, float)
        (A_x, A_y), px; ``2π |A| < 1`` (else the measured centroid folds over).
    """

    amplitude_px: tuple[float, float]

    def __post_init__(self) -> None:
        a = tuple(float(v) for v in self.amplitude_px)
        if len(a) != 2 or not all(math.isfinite(v) for v in a):
            raise InputError(f"an S-curve needs two finite amplitudes (x, y), got {a!r}")
        if max(abs(v) for v in a) * 2 * math.pi >= 1.0:
            raise InputError(f"S-curve amplitude {max(abs(v) for v in a):g} px: at or above "
                             f"1/(2 pi) = {1 / (2 * math.pi):.4f} px the centroid folds over")
        object.__setattr__(self, "amplitude_px", a)

    def value(self, xy: ArrayLike) -> Array:
        """``A sin(2π φ)`` (..., 2) px at positions ``xy`` (..., 2)."""
        xy = np.asarray(xy, dtype=float)
        return np.asarray(self.amplitude_px) * np.sin(2 * np.pi * np.mod(xy, 1.0))

    def inverse(self, m: ArrayLike) -> Array:
        """The position ``q`` whose centroid is ``m``: ``q + A sin 2πq = m`` per axis (Newton;
        one-to-one since ``2π|A| < 1``)."""
        m = np.asarray(m, dtype=float)
        A = np.asarray(self.amplitude_px)
        q = m - A * np.sin(2 * np.pi * m)
        for _ in range(_NEWTON_STEPS):
            ph = 2 * np.pi * q
            step = (q + A * np.sin(ph) - m) / (1.0 + 2 * np.pi * A * np.cos(ph))
            q = q - step
            if not np.any(np.abs(step) > _TOL_PX):
                break
        return q


@dataclass(frozen=True)
class Correction:
    """A correction on top of the camera model (see the module docstring for where it acts).

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    spline : SplineSurface or None
    s_curve : SCurveCorrection or None
    info : dict
        What the file records beside the numbers (smoothing, effective degrees of freedom,
        the cross-validation without/with, why it was chosen), JSON-ready.
    covariance_factor : ndarray, shape (K, r), or None
        ``F`` with the coefficients' covariance ``F Fᵀ`` (px²), K = :attr:`n_coefficients`
        in :meth:`coefficient_jacobian`'s order; None where it is not known (a file written
        before it was kept).
    """

    kind: str
    spline: SplineSurface | None = None
    s_curve: SCurveCorrection | None = None
    info: dict[str, Any] | None = None
    covariance_factor: Array | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise InputError(f"correction kind {self.kind!r}: expected one of "
                             f"{', '.join(KINDS)}")
        if ("spline" in self.kind) != (self.spline is not None) or (
                "s-curve" in self.kind) != (self.s_curve is not None):
            raise InputError(f"a {self.kind} correction needs exactly its parts")
        if self.covariance_factor is not None:
            F = np.asarray(self.covariance_factor, dtype=float)
            if F.ndim != 2 or F.shape[0] != self.n_coefficients or not np.isfinite(F).all():
                raise InputError(f"the coefficients' covariance factor must be finite, "
                                 f"{self.n_coefficients} rows (one per coefficient), got "
                                 f"shape {F.shape}")
            object.__setattr__(self, "covariance_factor", F)

    @property
    def n_coefficients(self) -> int:
        """K: the surface's 2·nx·ny (dx, then dy) and the S-curve's 2 (A_x, A_y)."""
        k = 0 if self.spline is None else 2 * self.spline.grid[0] * self.spline.grid[1]
        return k + (2 if self.s_curve is not None else 0)

    def coefficient_jacobian(self, m: ArrayLike) -> Array:
        """``∂p/∂c`` (M, 2, K), dimensionless: how the ideal pixel ``p = inverse(m)`` of
        measured pixels ``m`` (M, 2) moves with the coefficients ``c`` (the surface's dx in
        row-major (y, x) order, then its dy, then ``A_x, A_y``) at a fixed ``m``.

        From ``m = q + A sin 2πq`` and ``q = p + s(p)``: ``δq = −sin 2πq / (1 + 2πA cos 2πq)
        δA`` per axis, ``δp = (I + ∂s/∂p)⁻¹ (δq − B(p) δc_s)``.
        """
        m = np.asarray(m, dtype=float).reshape(-1, 2)
        n = len(m)
        cols = []
        q = m if self.s_curve is None else self.s_curve.inverse(m)
        p = self.inverse(m)
        if self.spline is not None:
            B = self.spline.basis(p)
            k = B.shape[1]
            Ds = np.zeros((n, 2, 2 * k))
            Ds[:, 0, :k] = -B
            Ds[:, 1, k:] = -B
            cols.append(Ds)
        if self.s_curve is not None:
            A = np.asarray(self.s_curve.amplitude_px)
            ph = 2 * np.pi * np.mod(q, 1.0)
            Dq = np.zeros((n, 2, 2))
            Dq[:, [0, 1], [0, 1]] = -np.sin(ph) / (1.0 + 2 * np.pi * A * np.cos(ph))
            cols.append(Dq)
        D = np.concatenate(cols, axis=-1)
        if self.spline is not None:
            g = self.spline.value_and_gradient(p)[1]
            D = np.linalg.solve(np.eye(2) + g, D)
        return D

    def forward(self, p: ArrayLike) -> Array:
        """The measured pixel (..., 2) of ideal pixels ``p`` (..., 2) of the camera model."""
        q = np.asarray(p, dtype=float)
        if self.spline is not None:
            q = q + self.spline.value(q)
        if self.s_curve is not None:
            q = q + self.s_curve.value(q)
        return q

    def inverse(self, m: ArrayLike) -> Array:
        """The ideal pixel (..., 2) whose measured pixel is ``m`` (..., 2): the S-curve
        removed, then the field (Newton with the surface's gradient); NaN stays NaN."""
        q = np.asarray(m, dtype=float)
        if self.s_curve is not None:
            q = self.s_curve.inverse(q)
        if self.spline is not None:
            p = q - self.spline.value(q)
            eye = np.eye(2)
            for _ in range(_NEWTON_STEPS):
                v, g = self.spline.value_and_gradient(p)
                f = p + v - q
                with np.errstate(invalid="ignore"):
                    step = np.linalg.solve(eye + g, f[..., None])[..., 0]
                p = p - step
                if not np.any(np.abs(step) > _TOL_PX):
                    break
            q = p
        return q

    # -- the file ------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """``{"kind", "acts", "spline": {"grid", "resolution_px", "coefficients_px"},
        "s_curve": {"amplitude_px": [Ax, Ay]}, ...info}``."""
        out: dict[str, Any] = {"kind": self.kind, "acts": ACTS}
        if self.spline is not None:
            nx, ny = self.spline.grid
            out["spline"] = {"grid": [nx, ny],
                             "resolution_px": list(self.spline.resolution),
                             "basis": "uniform cubic B-spline over -0.5 .. W-0.5, H-0.5",
                             "coefficients_px": self.spline.coefficients.tolist(),
                             "rms_px": self.spline.rms_px()}
        if self.s_curve is not None:
            out["s_curve"] = {"amplitude_px": list(self.s_curve.amplitude_px),
                              "model": "delta = A sin(2 pi phi) per axis, phi = q mod 1"}
        if self.covariance_factor is not None:
            F = self.covariance_factor
            out["coefficient_covariance"] = {
                "factor_px": [[float(f"{v:.4g}") for v in row] for row in F.tolist()],
                "meaning": "covariance of the coefficients (px^2) = F F^T, F (K, r): rows the "
                           "spline's dx (row-major y, x), its dy, then the S-curve's Ax, Ay",
                "shape": list(F.shape)}
        out.update(self.info or {})
        return out

    @classmethod
    def from_json(cls, d: Any, source: str = "<calibration>") -> Correction | None:
        """The correction of a file's ``"correction"`` (None for null), checked.

        Raises
        ------
        InputError
            Naming ``source`` and what is wrong.
        """
        if d is None:
            return None
        where = f"{source}: correction"
        if not isinstance(d, dict):
            raise InputError(f"{where} must be an object or null")
        kind = d.get("kind")
        if kind not in KINDS:
            raise InputError(f"{where}.kind {kind!r}: expected one of {', '.join(KINDS)}")
        spline = s_curve = None
        try:
            if "spline" in kind:
                s = d.get("spline")
                if not isinstance(s, dict):
                    raise InputError("spline must be an object")
                c = np.asarray(s.get("coefficients_px"), dtype=float)
                res = s.get("resolution_px")
                if not (isinstance(res, list) and len(res) == 2):
                    raise InputError("spline.resolution_px must be [width, height]")
                spline = SplineSurface((int(res[0]), int(res[1])), c)
                if list(spline.grid) != list(s.get("grid", spline.grid)):
                    raise InputError(f"spline.grid {s.get('grid')} is not the coefficients' "
                                     f"{list(spline.grid)}")
            if "s-curve" in kind:
                s = d.get("s_curve")
                if not isinstance(s, dict):
                    raise InputError("s_curve must be an object")
                a = s.get("amplitude_px")
                if not (isinstance(a, list) and len(a) == 2):
                    raise InputError("s_curve.amplitude_px must be [Ax, Ay]")
                s_curve = SCurveCorrection((float(a[0]), float(a[1])))
            F = None
            cc = d.get("coefficient_covariance")
            if cc is not None:  # older files have none: the surface's uncertainty is unknown
                if not isinstance(cc, dict) or not isinstance(cc.get("factor_px"), list):
                    raise InputError("coefficient_covariance must be an object with "
                                     "factor_px, a list of rows")
                F = np.asarray(cc["factor_px"], dtype=float)
                if F.ndim == 1 and F.size == 0:
                    F = F.reshape(0, 0)
            info = {k: v for k, v in d.items()
                    if k not in ("kind", "spline", "s_curve", "acts", "coefficient_covariance")}
            return cls(kind, spline, s_curve, info, F)
        except InputError as e:
            raise InputError(f"{where}: {e}") from None
        except (TypeError, ValueError):
            raise InputError(f"{where}: numbers expected") from None


#: Where the correction acts, as the file says it.
ACTS = ("direction -> pixel: q = p + spline(p), m = q + A sin(2 pi (q mod 1)), p the camera "
        "model's pixel; pixel -> direction: the inverse, then the camera model's unproject")


__all__ = ["ACTS", "Correction", "KINDS", "SCurveCorrection", "SplineSurface"]
