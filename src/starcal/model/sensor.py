"""What is known about a sensor before it is calibrated: detector geometry and design values."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from ..errors import InputError


@dataclass(frozen=True)
class Sensor:
    """Detector geometry and the nominal (design) focal length.

    Parameters
    ----------
    pixel_size_mm : (float, float)
        Pixel pitch (Dx, Dy) in mm.  Where it is unknown (night sky), use (1, 1) and read ``f``
        in px.
    resolution_px : (int, int)
        Detector (width, height) in px.
    focal_length_mm : float
        Nominal focal length in mm (in px where the pixel size is 1).
    """

    pixel_size_mm: tuple[float, float] = (5.5e-3, 5.5e-3)
    resolution_px: tuple[int, int] = (1024, 1024)
    focal_length_mm: float = 35.042

    def __post_init__(self) -> None:
        dx, dy = self.pixel_size_mm
        # Pixel units (night sky) use 1; physical pixels are micrometres.  Outside this range
        # the distortion bounds (∝ diagonal⁻⁴) underflow or overflow.
        for name, v in (("Dx", dx), ("Dy", dy)):
            if not (isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))
                    and math.isfinite(v) and 1e-6 <= v <= 10):
                raise InputError(f"pixel size {name} = {v!r} mm makes no sense "
                                 "(expected a value from 1e-6 to 10 mm)")
        w, h = self.resolution_px
        for name, v in (("width", w), ("height", h)):
            # NumPy integers and whole floats (1024.0) are whole numbers too.
            if not (isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))
                    and math.isfinite(v) and v == int(v) and 2 <= v <= 1_000_000):
                raise InputError(f"resolution {name} = {v!r} px makes no sense "
                                 "(expected an integer from 2 to 1000000)")
        w, h = int(w), int(h)
        f = self.focal_length_mm
        if not (isinstance(f, numbers.Real) and not isinstance(f, (bool, np.bool_))
                and math.isfinite(f) and f > 0):
            raise InputError(f"focal length {f!r} makes no sense (expected a positive finite value)")
        # A star sensor sees less than a hemisphere and more than a speck: the half-diagonal
        # field of view must lie between 0.01° and 80°.
        half = math.degrees(math.atan(math.hypot(w * dx, h * dy) / 2.0 / f))
        if not 0.01 <= half <= 80.0:
            raise InputError(f"focal length {f:g} with a {w}x{h} detector of {dx:g} x {dy:g} mm "
                             f"pixels gives a half field of view of {half:.3g} deg; expected "
                             "0.01 to 80 deg (wrong units?)")
        object.__setattr__(self, "pixel_size_mm", (float(dx), float(dy)))
        object.__setattr__(self, "resolution_px", (w, h))
        object.__setattr__(self, "focal_length_mm", float(f))

    @property
    def centre_px(self) -> tuple[float, float]:
        """Geometric centre of the detector in px ((0, 0) is the centre of the top-left pixel)."""
        w, h = self.resolution_px
        return (w - 1) / 2.0, (h - 1) / 2.0

    @property
    def diagonal_mm(self) -> float:
        """Length of the detector's diagonal in mm."""
        w, h = self.resolution_px
        dx, dy = self.pixel_size_mm
        return math.hypot(w * dx, h * dy)

    @property
    def half_fov_rad(self) -> float:
        """Half the diagonal field of view at the nominal focal length, in rad."""
        return math.atan(self.diagonal_mm / 2.0 / self.focal_length_mm)

    def contains(self, x, y, margin_px: float = 0.0):
        """Boolean mask: pixel (x, y) lies on the detector, widened by ``margin_px``."""
        w, h = self.resolution_px
        lo = -0.5 - margin_px
        return (x >= lo) & (x <= w - 0.5 + margin_px) & (y >= lo) & (y <= h - 0.5 + margin_px)


def parse_resolution(text: str, option: str = "--resolution") -> tuple[int, int]:
    """``"1024x768"`` -> ``(1024, 768)``, or an :class:`InputError` naming ``option``."""
    parts = str(text).lower().replace("×", "x").split("x")
    try:
        if len(parts) != 2:
            raise ValueError
        w, h = (int(p.strip()) for p in parts)
    except ValueError:
        raise InputError(f"{option} {text!r}: expected WIDTHxHEIGHT in px, e.g. 1024x1024") from None
    if w < 2 or h < 2 or w > 1_000_000 or h > 1_000_000:
        raise InputError(f"{option} {text!r}: width and height must be integers from 2 to 1000000")
    return w, h
