"""Figures (matplotlib is imported only inside this package).  Each function writes one image
atomically, in the format its file name's suffix names (PNG without one; see
:func:`image_format`); the library's core never imports this package."""

from .residuals import image_format, image_formats, residual_map, residual_maps, save_figure
from .thermal import thermal_curves

#: The figures a kind's report sections name (:class:`starcal.core.details.Figure`): each is
#: called as ``plot(path, **arguments)``.
FIGURES = {"residual_map": residual_map, "residual_maps": residual_maps,
           "thermal_curves": thermal_curves}

__all__ = ["FIGURES", "image_format", "image_formats", "residual_map", "residual_maps",
           "save_figure", "thermal_curves"]
