"""The report of ``starcal calibrate --report``: one self-contained HTML page.

The page holds the parameter table with uncertainties, the correlation matrix (with a warning
for pairs the data barely separate), the flagged outliers, the residual map and the distortion
field.  Images are embedded as base64 PNG, the style sheet is inline: the file needs nothing
else, works offline and can be mailed around.  It is written atomically.
"""

from __future__ import annotations

import base64
import html
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..io.atomic import write_text
from ..model.parameters import DESCRIPTIONS, UNITS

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
    return format(v, spec)


def _corr_colour(c: float) -> str:
    # Red for positive, blue for negative, white at 0.
    if not math.isfinite(c):
        return "#ddd"
    a = min(1.0, abs(c))
    r, g, b = (255, int(255 * (1 - a)), int(255 * (1 - a))) if c > 0 else \
        (int(255 * (1 - a)), int(255 * (1 - a)), 255)
    return f"rgb({r},{g},{b})"


def render_html(result, data, images: dict[str, str], *, title: str, cv: Any = None,
                source: str | None = None) -> str:
    """The HTML text of the report; ``images`` maps ``"residuals"``/``"distortion"`` to data URIs."""
    e = html.escape
    out = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\">",
           f"<title>{e(title)}</title><style>{_CSS}</style></head><body>",
           f"<h1>{e(title)}</h1>"]
    state = "converged" if result.success else "DID NOT CONVERGE"
    if not result.success:
        out.append(f"<p class=\"error\" id=\"not-converged\">The calibration did not converge: "
                   f"{e(result.message)}. Do not use these parameters.</p>")
    out.append(f"<p id=\"summary\">Data: {e(source or data.source)}. Method <b>{e(result.method)}</b>"
               f", {state}; loss {e(getattr(result, 'loss', 'linear'))}. Reprojection RMS "
               f"<b>{result.rms:.5f} px</b> over {result.n_points} positions with "
               f"{result.n_free} free parameters; " + (
                   f"residual scale {result.sigma_px:.4f} of the per-position σ (1 when the "
                   "given σ are right)" if result.sigma_is_scale else
                   f"implied per-frame centroid noise {result.sigma_px:.5f} px (positions "
                   "weighted by √n_frames)" if result.weight_source == "frames" else
                   f"implied centroid noise {result.sigma_px:.5f} px") + ".</p>")

    out.append("<h2>Parameters</h2>")
    out.append("<table id=\"parameters\"><tr><th class=\"name\">parameter</th>"
               "<th class=\"name\">meaning</th><th>value</th><th>± stderr</th>"
               "<th class=\"name\">unit</th></tr>")
    for name, v in result.params.items():
        se = result.stderr.get(name)
        se_txt = "(fixed)" if se is None else _fmt(se, ".3g")
        out.append(f"<tr><td class=\"name\">{e(name)}</td><td class=\"name\">"
                   f"{e(DESCRIPTIONS.get(name, ''))}</td><td>{v:.9g}</td><td>{se_txt}</td>"
                   f"<td class=\"name\">{e(UNITS.get(name, ''))}</td></tr>")
    out.append("</table>")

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
    flagged = list(getattr(result, "outliers", []))
    rs = getattr(result, "robust_sigma_px", math.nan)
    from ..core.robust import FLAG_THRESHOLD

    if flagged:
        out.append(f"<p class=\"warning\" id=\"outliers\">{len(flagged)} position(s) lie more "
                   f"than {FLAG_THRESHOLD:g} robust σ ({_fmt(rs, '.3g')} px) from the model:</p>")
        out.append("<table><tr><th>line</th><th>θ1, deg</th><th>θ2, deg</th><th>x, px</th>"
                   "<th>y, px</th><th>residual, px</th><th>robust σ</th></tr>")
        for o in flagged:
            out.append(f"<tr><td>{o.line if o.line is not None else o.index}</td>"
                       f"<td>{o.theta1_deg:.6g}</td><td>{o.theta2_deg:.6g}</td>"
                       f"<td>{o.x_px:.3f}</td><td>{o.y_px:.3f}</td>"
                       f"<td>{o.residual_px:.4g}</td><td>{o.residual_sigma:.3g}</td></tr>")
        out.append("</table>")
    else:
        out.append(f"<p id=\"outliers\">No position lies more than {FLAG_THRESHOLD:g} robust σ "
                   f"({_fmt(rs, '.3g')} px) from the model.</p>")

    if cv is not None:
        out.append("<h2>Cross-validation</h2>")
        out.append(f"<p id=\"cross-validation\">{e(cv.summary())}</p>")

    out.append("<h2>Residual map</h2>")
    out.append(f"<img id=\"residual-map\" alt=\"residual map\" src=\"{images['residuals']}\">")
    out.append("<h2>Distortion field</h2>")
    out.append("<p>Where the fitted lens distortion moves a star (arrows exaggerated; colour: "
               "magnitude).</p>")
    out.append(f"<img id=\"distortion-field\" alt=\"distortion field\" "
               f"src=\"{images['distortion']}\">")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def write_report(path: str | os.PathLike, result, data, *, cv: Any = None,
                 title: str = "starcal calibration report", source: str | None = None) -> None:
    """Write the self-contained HTML report of a lab calibration, atomically.

    Parameters
    ----------
    path : path of the HTML file
    result : CalibrationResult
    data : LabData
        The data of the fit (for the residual map).
    cv : CrossValidation, optional
        Printed when given.
    """
    from ..plots.distortion import distortion_field
    from ..plots.residuals import residual_map

    with tempfile.TemporaryDirectory(prefix="starcal-report-") as tmp:
        res_png = Path(tmp) / "residuals.png"
        dist_png = Path(tmp) / "distortion.png"
        residual_map(res_png, data.xy, result.residuals, result.sensor.resolution_px,
                     title=f"Residuals, {result.method}", rms=result.rms,
                     flagged=getattr(result, "flagged", None))
        distortion_field(dist_png, result.params, result.sensor.resolution_px)
        images = {"residuals": _png_data_uri(res_png), "distortion": _png_data_uri(dist_png)}
    write_text(path, render_html(result, data, images, title=title, cv=cv, source=source))


__all__ = ["CORRELATION_WARNING", "render_html", "write_report"]
