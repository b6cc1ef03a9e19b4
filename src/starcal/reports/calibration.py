"""The calibration report (``starcal calibrate --report``, ``calibrate-sky --report``): one
self-contained HTML page for lab and night-sky calibrations alike.

The page holds the parameter table with uncertainties, the correlation matrix (with a warning
for pairs the data barely separate), the flagged outliers, the cross-validation, the residual
map of all points, the distortion field, the model-selection table, the kind's own sections
(its result's ``details``, :meth:`starcal.core.details.Details.report_sections`: on the sky the
per-image table and residual maps), and the pointing-uncertainty map (the relative
1σ direction error as a heat map, the absolute figure beside it).  Images are embedded as base64 PNG, the style
sheet is inline: the file needs nothing else, works offline and can be mailed around.  It is
written atomically.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..io.atomic import write_text
from ..model.parameters import DESCRIPTIONS

#: |correlation| above which a pair is reported as nearly inseparable.
CORRELATION_WARNING = 0.95

_CSS = """
body { font-family: system-ui, sans-serif; max-width: 980px; margin: 2em auto; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; }
table { border-collapse: collapse; font-size: 0.9em; }
td, th { border: 1px solid #ccc; padding: 3px 7px; text-align: right; }
th { background: #f2f2f2; } td.name, th.name { text-align: left; }
.warning { background: #fff3cd; border-left: 4px solid #e0a800; padding: 6px 10px; }
.error { background: #f8d7da; border-left: 4px solid #c82333; padding: 6px 10px; font-weight: bold; }
img { max-width: 100%; border: 1px solid #ddd; }
"""


def _png_data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _fmt(v: Any, spec: str = ".6g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—" if v is None else html.escape(str(v))
    if isinstance(v, str):
        return html.escape(v)
    return format(v, spec)


def _corr_colour(c: float) -> str:
    # Red for positive, blue for negative, white at 0.
    if not math.isfinite(c):
        return "#ddd"
    a = min(1.0, abs(c))
    r, g, b = (255, int(255 * (1 - a)), int(255 * (1 - a))) if c > 0 else \
        (int(255 * (1 - a)), int(255 * (1 - a)), 255)
    return f"rgb({r},{g},{b})"


def _noise_text(result) -> str:
    if result.sigma_is_scale:
        return (f"residual scale {result.sigma_px:.4f} of the given σ (1 when they are right)")
    if result.weight_source == "frames":
        return (f"implied per-frame centroid noise {result.sigma_px:.5f} px (positions weighted "
                "by √n_frames)")
    return f"implied centroid noise {result.sigma_px:.5f} px"


def _table(rows: list[list[str]], head: list[str], *, table_id: str | None = None,
           left: int = 1) -> list[str]:
    # Cells are already escaped/formatted; the first `left` columns are left-aligned names.
    e = html.escape
    tid = f" id=\"{table_id}\"" if table_id else ""
    out = [f"<table{tid}><tr>" + "".join(
        f"<th class=\"name\">{e(h)}</th>" if j < left else f"<th>{e(h)}</th>"
        for j, h in enumerate(head)) + "</tr>"]
    for r in rows:
        out.append("<tr>" + "".join(f"<td class=\"name\">{c}</td>" if j < left else f"<td>{c}</td>"
                                    for j, c in enumerate(r)) + "</tr>")
    out.append("</table>")
    return out


def render_html(result, images: dict[str, str], *, title: str, cv: Any = None,
                selection: Any = None, source: str | None = None,
                solving: dict | None = None, sections: list | None = None) -> str:
    """The HTML text of the report.

    Parameters
    ----------
    result : CalibrationResult
    images : dict
        Data URIs of ``"residuals"``, ``"distortion"``, ``"pointing"`` (the heat map) and of
        the kind's figures under their element ids (:class:`starcal.core.details.Figure`);
        ``"pointing_map"``: the :class:`~starcal.core.pointing.PointingMap` beside the heat
        map (optional).
    title : str
    cv : CrossValidation, optional
    selection : starcal.sky.select.Selection, optional
    source : str, optional
        What the data were (a file name); default ``result.data.source``.
    solving : dict, optional
        ``ImagesResult.as_json()``: the "Plate solving" section.
    sections : list of Section, optional
        The kind's sections; default ``result.details.report_sections(result, cv)``.
    """
    e = html.escape
    data = result.data
    noun = data.point_noun
    out = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\">",
           f"<title>{e(title)}</title><style>{_CSS}</style></head><body>",
           f"<h1>{e(title)}</h1>"]
    state = ("converged" if result.success else
             "converged but NOT BELIEVABLE" if result.converged else "DID NOT CONVERGE")
    if not result.converged:
        out.append(f"<p class=\"error\" id=\"not-converged\">The calibration did not converge: "
                   f"{e(result.message)}. Do not use these parameters.</p>")
    elif not result.success:
        # The solver converged, but the answer failed the checks of starcal.core.diagnosis.
        causes = result.diagnosis.causes if result.diagnosis is not None else ()
        why = "; ".join(causes) if causes else result.message
        out.append(f"<p class=\"error\" id=\"not-believable\">The solver converged, but the "
                   f"calibration is not believable: {e(why)}. Do not use these parameters.</p>")
    details = result.details
    # The headline (as in the summary and the JSON): a robust fit's RMS over the points it
    # does not flag, every point's beside it.
    head = result.rms_headline()
    head = head.replace(f"RMS {result.rms_unflagged_px:.5f} px",
                        f"RMS <b>{result.rms_unflagged_px:.5f} px</b>", 1)
    out.append(f"<p id=\"summary\">Data: {e(source or data.source)} ({result.kind}). Method "
               f"<b>{e(result.method)}</b>, {state}; loss {e(result.loss)}"
               + (f" (scale {result.loss_scale:.4g} px)" if result.loss_scale else "")
               + f". Reprojection {head} with {result.n_free} free "
               f"parameters; {e(_noise_text(result))}.</p>")

    out.append("<h2>Parameters</h2>")
    rows = []
    for name, v in result.params.items():
        se = result.stderr.get(name)
        rows.append([e(name), e(DESCRIPTIONS.get(name, "")), f"{v:.9g}",
                     "(fixed)" if se is None else _fmt(se, ".3g"), e(result.units.get(name, ""))])
    out += _table(rows, ["parameter", "meaning", "value", "± stderr", "unit"],
                  table_id="parameters", left=2)

    out.append("<h2>Correlation of the free parameters</h2>")
    names = list(result.free_names)
    C = np.asarray(result.correlation, dtype=float)
    out.append("<table id=\"correlation\"><tr><th></th>"
               + "".join(f"<th>{e(n)}</th>" for n in names) + "</tr>")
    for i, a in enumerate(names):
        cells = "".join(f"<td style=\"background:{_corr_colour(C[i, j])};"
                        f"color:{'#fff' if abs(C[i, j]) > 0.6 else '#222'}\">"
                        f"{_fmt(C[i, j], '+.2f')}</td>" for j in range(len(names)))
        out.append(f"<tr><th class=\"name\">{e(a)}</th>{cells}</tr>")
    out.append("</table>")
    pairs = result.strongly_correlated(CORRELATION_WARNING)
    if pairs:
        out.append("<div class=\"warning\" id=\"correlation-warnings\"><p>Nearly inseparable "
                   f"(|correlation| &gt; {CORRELATION_WARNING:g}): the data barely tell these "
                   "apart, so each one's stderr is large although the reprojection error "
                   "hardly notices (a tilt of the sensor shifts the whole image like a moved "
                   "principal point).</p><ul>")
        out.extend(f"<li>{e(a)} and {e(b)}: {c:+.4f}</li>" for a, b, c in pairs)
        out.append("</ul></div>")
    for w in result.warnings:
        out.append(f"<p class=\"warning\">{e(w)}</p>")

    out.append("<h2>Outliers</h2>")
    rs = result.robust_sigma_px
    if result.outliers:
        out.append(f"<p class=\"warning\" id=\"outliers\">{len(result.outliers)} {noun}(s) lie "
                   f"more than {result.outlier_threshold:.3g} robust σ ({_fmt(rs, '.3g')} px) from the "
                   "model:</p>")
        fields = [f.name for f in dataclasses.fields(result.outliers[0])]
        rows = [[_fmt(getattr(o, f), ".6g") for f in fields] for o in result.outliers]
        out += _table(rows, fields, left=0)
    else:
        out.append(f"<p id=\"outliers\">No {noun} lies more than {result.outlier_threshold:.3g} robust σ "
                   f"({_fmt(rs, '.3g')} px) from the model.</p>")

    if cv is not None:
        out.append("<h2>Cross-validation</h2>")
        out.append(f"<p id=\"cross-validation\">{e(cv.summary())}</p>")

    if selection is not None:
        out.append("<h2>Model selection</h2>")
        bmin = min(c.bic for c in selection.candidates)
        rows = [[e(c.name) + (" (chosen)" if c.name == selection.chosen else ""),
                 e(",".join(c.fit.free_names)), str(c.fit.n_free), f"{c.fit.rms_px:.4f}",
                 _fmt(c.held_out_rms_px, ".4f"), f"{c.bic - bmin:.1f}",
                 "yes" if c.fit.success and (c.cv is None or c.cv.converged) else
                 "NO" if not c.fit.converged or not (c.cv is None or c.cv.converged) else
                 "not believable"]
                for c in selection.candidates]
        out.append(f"<p>Chosen: <b>{e(selection.chosen)}</b>, by {e(selection.rule)} (ties "
                   f"within 1e-4 px go to fewer parameters); BIC prefers "
                   f"{e(selection.by_bic)}.</p>")
        out += _table(rows, ["model", "free intrinsics", "P", "RMS px", "held-out px", "ΔBIC",
                             "converged"], table_id="model-selection", left=2)

    if solving is not None:
        # calibrate-sky --images: how each image was solved and how its stars were found.
        out.append("<h2>Plate solving</h2>")
        choice = solving.get("centroid_choice")
        extra = solving.get("sigma_extra_px")
        out.append(f"<p>Centroids: <b>{e(str(solving.get('centroids')))}</b>"
                   + (f" (chosen by leave-one-image-out RMS over {choice['stars']} stars: "
                      + ", ".join(f"{e(k)} {v:.4f} px" for k, v in choice["loio_px"].items())
                      + ")" if choice else "")
                   + (f"; each star's σ is its fit's with {extra:.4f} px per axis added"
                      if extra is not None else "") + ".</p>")
        rows = [[e(r["image"]), "yes" if r["solved"] else "no",
                 _fmt(r["solve_s"], ".2f"), str(r["matched"]), str(r["measured"]),
                 str(r["added"]), str(r["stars"]),
                 e((r.get("time_utc") or "-").replace(".000000", "")),
                 e(r.get("time_note") or ""),
                 e(r["note"] or ("cached" if r["cached"] else ""))]
                for r in solving.get("images", [])]
        out += _table(rows, ["image", "solved", "solve s", "matched", "measured", "added",
                             "stars", "time UTC", "time from", "note"],
                      table_id="plate-solving")
        out += _table([[str(p["pass"]), str(p["stars"]), str(p["added"]), str(p["flagged"]),
                        f"{p['rms_px']:.4f}"] for p in solving.get("passes", [])],
                      ["pass", "stars", "added", "flagged", "RMS px"], table_id="passes")
        passes = solving.get("passes") or []
        if passes:
            # The passes' fits are the working model's, not the calibration's: say so where
            # the numbers differ from the Outliers section's, so that neither looks wrong.
            working = solving.get("working_model")
            last = passes[-1]
            n_out = len(result.outliers)
            out.append(f"<p id=\"passes-note\">Each pass is a fit of the working model"
                       + (f" ({e(','.join(working))})" if working else "")
                       + f" that finds more stars; its last flagged {last['flagged']} of "
                       f"{last['stars']} stars. The calibration above "
                       f"({e(','.join(result.free_names))}) flags {n_out} of "
                       f"{result.n_points}: the Outliers section lists "
                       + ("them" if n_out else "none") + (
                           "; the two fits differ in their model, so a star near the "
                           "threshold may be flagged by one only" if n_out != last["flagged"]
                           else "") + ".</p>")

    pm = images.get("pointing_map")
    if pm is not None:
        out += _pointing_section(pm, images.get("pointing"))

    out.append("<h2>Residual map</h2>")
    out.append(f"<img id=\"residual-map\" alt=\"residual map\" src=\"{images['residuals']}\">")
    if sections is None:  # the kind's own sections (starcal.core.details.Details)
        sections = details.report_sections(result, cv) if details is not None else []
    for section in sections:
        out += _section(section, images)
    out.append("<h2>Distortion field</h2>")
    out.append("<p id=\"distortion-caption\">Where the fitted lens distortion moves a star: "
               "the arrows show its direction, exaggerated (the key above the plot gives "
               "their scale); the colour and the contours its size |distortion| in px (the "
               "colour bar).</p>")
    out.append(f"<img id=\"distortion-field\" alt=\"distortion field\" "
               f"src=\"{images['distortion']}\">")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def _section(section, images: dict[str, Any]) -> list[str]:
    # One kind's section (starcal.core.details.Section): its text, its table, its figures (the
    # data URIs in ``images`` under each figure's element id; a figure not drawn is left out).
    e = html.escape
    out = [f"<h2>{e(section.title)}</h2>"]
    out += [f"<p>{e(p)}</p>" for p in section.paragraphs]
    if section.header:
        out += _table([[e(c) for c in row] for row in section.rows], list(section.header),
                      table_id=section.table_id or None)
    for fig in section.figures:
        uri = images.get(fig.element_id)
        if uri is not None:
            out.append(f"<img id=\"{e(fig.element_id)}\" alt=\"{e(fig.alt)}\" src=\"{uri}\">")
    return out


def _pointing_section(pmap, uri: str | None) -> list[str]:
    # The relative map as a heat map with the absolute figure beside it.
    out = ["<h2>Pointing uncertainty</h2>"]
    if not pmap.finite:
        out.append("<p class=\"warning\" id=\"pointing\">Not determined: the covariance of "
                   "the intrinsics is not finite.</p>")
        return out
    worst, wx, wy = pmap.worst_relative()
    lo, hi = pmap.absolute_range()
    rows = [["between stars (relative), median", f"{pmap.median_relative():.3g}"],
            ["between stars (relative), worst", f"{worst:.3g} at ({wx:.0f}, {wy:.0f}) px"],
            ["absolute (sensor frame)", f"{lo:.4g}" if f"{lo:.4g}" == f"{hi:.4g}"
             else f"{lo:.4g} – {hi:.4g}"]]
    out.append("<p>The 1σ angle between the true and the calibrated direction of a star imaged "
               "at a pixel, from the covariance of the intrinsics (delta method). "
               "<i>Relative</i>: after the single rotation that best aligns the calibrated "
               "with the true directions over the whole detector: the geometry between stars "
               "that an attitude solution uses. <i>Absolute</i>: in the sensor frame; the "
               "difference is an alignment (boresight) error of the sensor.</p>")
    out.append("<div style=\"display:flex;gap:1.5em;align-items:flex-start\">")
    if uri is not None:
        out.append(f"<img id=\"pointing-map\" alt=\"relative pointing uncertainty map\" "
                   f"style=\"max-width:65%\" src=\"{uri}\">")
    out += _table(rows, ["1σ", "arcsec"], table_id="pointing")
    out.append("</div>")
    return out


def write_report(path: str | os.PathLike, result, *, cv: Any = None, selection: Any = None,
                 title: str | None = None, source: str | None = None,
                 images: dict | None = None, pointing: Any = None,
                 correction: Any = None) -> None:
    """Write the self-contained HTML report of a calibration (lab or sky), atomically.

    Parameters
    ----------
    path : path of the HTML file
    result : CalibrationResult
    cv : CrossValidation, optional
    selection : starcal.sky.select.Selection, optional
    title, source : str, optional
    images : dict, optional
        ``ImagesResult.as_json()`` of ``calibrate-sky --images``: a "Plate solving" section
        (every image given, solved or why not, its stars at each step; the centroid method;
        each pass).
    pointing : PointingOutcome, optional
        The result's pointing map where the caller has it (computed here otherwise).
    correction : starcal.core.correction.Chosen, optional
        ``--correction``: a section with each candidate's held-out figures and the choice.
    """
    from ..core.pointing import result_pointing
    from ..plots.distortion import distortion_field
    from ..plots.pointing import pointing_heat_map
    from ..plots import FIGURES
    from ..plots.residuals import residual_map

    from ..core.checks import require_type
    from ..core.result import CalibrationResult

    require_type(result, CalibrationResult, "write_report(result)")
    data = result.data
    title = title or f"starcal {result.kind} calibration report"
    with tempfile.TemporaryDirectory(prefix="starcal-report-") as tmp:
        pngs = {"residuals": Path(tmp) / "residuals.png",
                "distortion": Path(tmp) / "distortion.png"}
        residual_map(pngs["residuals"], data.xy, result.residuals,
                     result.sensor.resolution_px,
                     title=f"Residuals, {result.method}" + (
                         result.details.residual_title() if result.details is not None else ""),
                     rms=result.rms_px, flagged=result.flagged)
        distortion_field(pngs["distortion"], result.parameters.as_dict(),
                         result.sensor.resolution_px)
        sections = (result.details.report_sections(result, cv)
                    if result.details is not None else [])
        if correction is not None:
            from ..core.correction import report_section

            sections = [*sections, report_section(correction)]
        for fig in (f for sec in sections for f in sec.figures):
            pngs[fig.element_id] = Path(tmp) / f"{fig.element_id}.png"
            FIGURES[fig.plot](pngs[fig.element_id], **fig.arguments)
        # None: a model not invertible over its detector.
        pmap = (pointing if pointing is not None else result_pointing(result)).map
        if pmap is not None and pmap.finite:
            pngs["pointing"] = Path(tmp) / "pointing.png"
            pointing_heat_map(pngs["pointing"], pmap, result.sensor.resolution_px,
                              principal_point=(result.params["u0"], result.params["v0"]))
        pictures: dict[str, Any] = {k: _png_data_uri(p) for k, p in pngs.items()}
        pictures["pointing_map"] = pmap
    write_text(path, render_html(result, pictures, title=title, cv=cv, selection=selection,
                                 source=source, solving=images, sections=sections))


__all__ = ["CORRELATION_WARNING", "render_html", "write_report"]
