"""The part of a result that belongs to one kind of problem, and how it shows itself.

A :class:`~starcal.core.result.CalibrationResult` is the same for every kind of data; what only
one kind has (the night sky's attitude per image, say) is its ``details``: an object of the
kind's own class that implements :class:`Details`.  The JSON writer, the console summary and the
HTML report ask it for its entries, its phrase and its sections; none of them names a kind, so a
new kind of problem adds its package and nothing in those three.

The report sections are data (:class:`Section`: text, a table, figures named by a key of
:data:`starcal.plots.FIGURES` with their arguments), so that the kinds never import plotting.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Protocol


@dataclass(frozen=True)
class Figure:
    """A figure of a report section, drawn by the report layer.

    Attributes
    ----------
    plot : str
        A key of :data:`starcal.plots.FIGURES`: the function that draws it to a PNG path
        (``plot(path, **arguments)``).
    arguments : mapping
        Its keyword arguments (arrays, names, the detector size).
    element_id, alt : str
        The HTML ``id`` and alternative text of the picture.
    """

    plot: str
    arguments: Mapping[str, Any]
    element_id: str
    alt: str


@dataclass(frozen=True)
class Section:
    """One section of the HTML report, as data.

    Attributes
    ----------
    title : str
    paragraphs : tuple of str
        Plain text (escaped by the report).
    header : tuple of str
        Column names of the table; empty: no table.
    rows : tuple of tuple of str
        The table's cells, already formatted.
    table_id : str
        The table's HTML ``id``.
    figures : tuple of Figure
    """

    title: str
    paragraphs: tuple[str, ...] = ()
    header: tuple[str, ...] = ()
    rows: tuple[tuple[str, ...], ...] = ()
    table_id: str = ""
    figures: tuple[Figure, ...] = field(default=())


class Details(Protocol):
    """What a kind's details give the faces (:mod:`starcal.io.calibration_json`, the summary,
    :mod:`starcal.reports.calibration`)."""

    def where(self) -> str:
        """Where the points are, after their count (``"in 8 images"``; may be empty)."""
        ...

    def parameter_breakdown(self, result: Any) -> str:
        """How the free parameters split, in parentheses after their count (may be empty)."""
        ...

    def json_entries(self, result: Any, cv: Any) -> tuple[dict[str, Any], dict[str, Any]]:
        """Entries of the calibration JSON: those of its ``"fit"`` object, and its top-level
        keys (``cv``: the cross-validation, or None)."""
        ...

    def report_sections(self, result: Any, cv: Any) -> list[Section]:
        """The report's sections of this kind, in order, after the common ones."""
        ...

    def residual_title(self) -> str:
        """What the residual map of every point is of (``", all images"``; may be empty)."""
        ...


__all__ = ["Details", "Figure", "Section"]
