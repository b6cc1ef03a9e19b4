"""What ``--correction`` asks for: the spec and its parser, with the standard library only.

A bad ``--correction`` is an argument error, which must not wait for numpy (issue 20, item 1);
:mod:`.correction` fits what this names.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from ..errors import InputError

_SPEC = re.compile(r"^(?:(none|auto|s-curve)|spline(?::(\d+)x(\d+))?(\+s-curve)?)$")


@dataclass(frozen=True)
class CorrectionSpec:
    """What ``--correction`` asks for.

    Attributes
    ----------
    kind : str
        ``none``, ``auto``, ``spline``, ``s-curve`` or ``spline+s-curve``.
    grid : (int, int) or None
        Control points (nx, ny) where stated (``spline:NxM``); None: :func:`.correction.default_grid`.
    """

    kind: str
    grid: tuple[int, int] | None = None

    @property
    def spline(self) -> bool:
        return "spline" in self.kind

    @property
    def s_curve(self) -> bool:
        return "s-curve" in self.kind

    @property
    def text(self) -> str:
        if self.grid is None or not self.spline:
            return self.kind
        return self.kind.replace("spline", f"spline:{self.grid[0]}x{self.grid[1]}")


def parse_correction(text: str | None, option: str = "--correction") -> CorrectionSpec:
    """``none``, ``auto``, ``spline[:NxM]``, ``s-curve`` or ``spline[:NxM]+s-curve``.

    Raises
    ------
    InputError
        Anything else, or a grid below 4 x 4 control points.
    """
    t = "none" if text is None else str(text).strip().lower()
    m = _SPEC.match(t)
    if not m:
        raise InputError(f"{option} {text!r}: expected none, auto, spline[:NxM], s-curve or "
                         "spline[:NxM]+s-curve (e.g. spline:8x8)")
    if m.group(1):
        return CorrectionSpec(m.group(1))
    grid = None
    if m.group(2):
        grid = (int(m.group(2)), int(m.group(3)))
        if min(grid) < 4 or max(grid) > 64:
            raise InputError(f"{option} {text!r}: a cubic spline grid needs 4 to 64 control "
                             "points per axis")
    return CorrectionSpec("spline+s-curve" if m.group(4) else "spline", grid)
