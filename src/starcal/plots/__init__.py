"""Figures (matplotlib is imported only inside this package).  Each function writes one PNG
atomically; the library's core never imports this package."""

from .residuals import residual_map, residual_maps

__all__ = ["residual_map", "residual_maps"]
