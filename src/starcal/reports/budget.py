"""The error budget's report (``starcal budget --report``): one self-contained HTML page with
the classes per axis (1σ and the 3σ total), a bar chart of them, the stars per pointing, the
S-curve and the low-frequency residual field."""

from __future__ import annotations

import html
import math
import os
import tempfile
from pathlib import Path

from ..io.atomic import write_text
from .calibration import _CSS, _png_data_uri, _table


def _fmt(v, spec: str = ".3g") -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(
        v, spec)


def render_budget_html(budget, images: dict[str, str], *, title: str, source: str) -> str:
    """The HTML text: ``images`` holds the data URIs of ``"bars"`` and, where the budget has a
    residual map, ``"fov"``."""
    e = html.escape
    d = budget.to_json()
    out = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\">",
           f"<title>{e(title)}</title><style>{_CSS}</style></head><body>",
           f"<h1>{e(title)}</h1>",
           f"<p id=\"summary\">Calibration {e(source)}: 1σ attitude error per axis of the "
           "sensor (X, Y across the boresight, Z roll about it), arcsec, per class of "
           "ECSS-E-ST-60-20C; a class that cannot be computed says why.</p>"]
    rows = []
    for name, c in d["classes"].items():
        rows.append([e(name.replace("_", " ")), _fmt(c.get("x_arcsec")),
                     _fmt(c.get("y_arcsec")), _fmt(c.get("z_arcsec")),
                     e(c.get("reason") or "")])
    t3 = d["classes"]["total"]["three_sigma"]
    rows.append(["total, 3σ", _fmt(t3["x_arcsec"]), _fmt(t3["y_arcsec"]),
                 _fmt(t3["z_arcsec"]), ""])
    lb = d["liebe_2002"]
    rows.append(["Liebe (2002), beside the NEA", _fmt(lb.get("x_arcsec")),
                 _fmt(lb.get("y_arcsec")), _fmt(lb.get("z_arcsec")), ""])
    out.append("<h2>Classes</h2>")
    out += _table(rows, ["class", "X arcsec", "Y arcsec", "Z arcsec", "not computed"],
                  table_id="budget")
    if "bars" in images:
        out.append(f"<img id=\"budget-bars\" alt=\"each class per axis\" "
                   f"src=\"{images['bars']}\">")
    s = d["stars_per_pointing"]
    out.append("<h2>Stars and noise</h2>")
    out.append(f"<p id=\"stars\">{d['n_pointings']} pointings to magnitude "
               f"{d['magnitude_limit']:g} ({e(d['catalogue'])}): median {s['median']:g} stars "
               f"per pointing (5–95 %: {s['p05']:g}–{s['p95']:g}); availability "
               f"{100 * d['availability']['fraction']:.1f} % with at least "
               f"{d['availability']['min_stars']}. Centroid σ "
               f"{d['centroid_noise']['sigma_px']:.4g} px per axis "
               f"({e(d['centroid_noise']['source'])}).</p>")
    sc = d["s_curve"]
    if sc is not None:
        out.append(f"<p id=\"s-curve\">S-curve δ = A sin(2π φ): A = "
                   f"{_fmt(sc.get('amplitude_px'), '.3g')} ± {_fmt(sc.get('stderr_px'), '.2g')} "
                   "px.</p>")
    fm = d["fov_map"]
    if fm is not None:
        out.append("<h2>Low-frequency residual field</h2>")
        out.append(f"<p id=\"fov-map\">RMS {_fmt(fm['rms_px'], '.3g')} ± "
                   f"{_fmt(fm['rms_stderr_px'], '.2g')} px (the noise's share removed), peak "
                   f"{_fmt(fm['peak_px'], '.3g')} px, over {fm['bins'][0]} × {fm['bins'][1]} "
                   "bins.</p>")
        if "fov" in images:
            out.append(f"<img id=\"fov-field\" alt=\"binned residual field\" "
                       f"src=\"{images['fov']}\">")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def write_budget_report(path: str | os.PathLike, budget, resolution: tuple[int, int], *,
                        source: str, title: str = "starcal error budget") -> None:
    """Write the budget's report atomically (figures embedded as PNG)."""
    from ..plots.budget import budget_bars, fov_field

    d = budget.to_json()["classes"]
    bars = {n: (c.get("x_arcsec"), c.get("y_arcsec"), c.get("z_arcsec")) for n, c in d.items()}
    with tempfile.TemporaryDirectory(prefix="starcal-budget-") as tmp:
        pngs = {"bars": Path(tmp) / "bars.png"}
        budget_bars(pngs["bars"], bars)
        m = budget.residual_map
        if m is not None:
            pngs["fov"] = Path(tmp) / "fov.png"
            fov_field(pngs["fov"], m.x_edges_px, m.y_edges_px, m.mean_px, resolution)
        uris = {k: _png_data_uri(p) for k, p in pngs.items()}
    write_text(path, render_budget_html(budget, uris, title=title, source=source))


__all__ = ["render_budget_html", "write_budget_report"]
