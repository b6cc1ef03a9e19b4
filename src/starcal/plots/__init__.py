"""Figures (matplotlib is imported only inside this package).  Each function writes one image
atomically, in the format its file name's suffix names (PNG without one; see
:func:`image_format`); the library's core never imports this package."""

from .residuals import image_format, image_formats, residual_map, residual_maps, save_figure

#: The figures a kind's report sections name (:class:`starcal.core.details.Figure`): each is
#: called as ``plot(path, **arguments)``.
FIGURES = {"residual_map": residual_map, "residual_maps": residual_maps}

__all__ = ["FIGURES", "image_format", "image_formats", "residual_map", "residual_maps",
           "save_figure"]
