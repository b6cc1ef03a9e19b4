"""The report of ``starcal reproduce``: CSV files, figures, Markdown and a self-contained HTML page.

The report is built once as a list of blocks (headings, paragraphs, tables, figures) and
rendered twice, so the Markdown and the HTML always say the same.  Every file is written
atomically; the reading of the numbers is generated from the numbers.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import math
import os
from pathlib import Path
from typing import Any, Sequence

from ..experiments.paper import PAPER_RMS
from ..experiments.reproduce import GUESS_NOISE_PX, TABLE2_FRAME_NOISE_PX, ReproduceResult
from ..experiments.trials import SUCCESS_TOLERANCE
from ..errors import InputError
from ..io.atomic import atomic_path, output_target, pause_point, write_text

#: Columns of trials.csv, in order.
TRIAL_COLUMNS = ("experiment", "point", "x", "trial", "method", "noise_px", "n_frames",
                 "effective_noise_px", "n_points", "guess_error", "data_seed", "solver_seed",
                 "rms_px", "floor_px", "optimum_rms_px", "noise_ms_px2", "model_error_px",
                 "converged", "believable", "success", "nit", "nfev", "time_ms", "error")
SUMMARY_COLUMNS = ("experiment", "point", "x", "method", "n_points", "effective_noise_px",
                   "n_trials", "n_failed", "rms_px", "rms_sd_px", "floor_px", "rms_over_floor",
                   "ratio_sd", "optimum_rms_px", "rms_over_optimum", "model_error_px", "crb_px",
                   "model_error_over_crb", "success_rate", "converged_rate", "time_ms",
                   "paper_rms_px", "rms_cv_px", "cv_over_floor", "cv_ratio_sd")

#: How far the headline curve may sit from the floor (the issue's criterion).
FLOOR_TOLERANCE = 0.02
#: Fewest trials per point for which the control-variate verdict is given.
MIN_JUDGED_TRIALS = 10

_WHY = {
    "woa": "WOA alone is a population search that spends its budget without a local "
           "refinement, so it stops short of the optimum; here it searches the whole default "
           "box of an unknown sensor (φ3 over the circle, the principal point anywhere), and "
           "even a box 1/100 as wide centred on the truth leaves it at 0.3–0.6 px (measured, "
           "σ = 0.04 px), so the paper's 0.12–0.17 px implies a box set close around the "
           "answer, which the paper does not give",
    "li": "Li's method evaluates the distortion at the observed (distorted) points rather than "
          "the ideal ones, a model bias that more data do not remove",
    "two-step": "the two-step method fits f, principal point and tilts without distortion and "
                "then the distortion with those held, so it ignores their coupling",
    "woa-lm": "its LM stage stops short of the optimum in some trials",
    "lm": "LM from the nominal start stops short of the optimum in some trials",
}


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _csv_value(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_csv(path: str | os.PathLike, rows: Sequence[dict[str, Any]],
              columns: Sequence[str]) -> None:
    """Rows (dicts) to a CSV file with a header, atomically; floats at full precision."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_csv_value(r.get(c)) for c in columns])
    write_text(path, buf.getvalue())


# -- the document --------------------------------------------------------------------------
class _Doc:
    def __init__(self) -> None:
        self.blocks: list[tuple] = []

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", level, text))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def bullets(self, items: Sequence[str]) -> None:
        self.blocks.append(("ul", list(items)))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
        self.blocks.append(("table", list(header), [list(r) for r in rows]))

    def figure(self, file: str, caption: str) -> None:
        self.blocks.append(("img", file, caption))

    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            if b[0] == "h":
                out.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                out.append(b[1])
            elif b[0] == "ul":
                out.append("\n".join(f"- {i}" for i in b[1]))
            elif b[0] == "table":
                out.append("\n".join(["| " + " | ".join(b[1]) + " |",
                                      "|" + "---|" * len(b[1])]
                                     + ["| " + " | ".join(r) + " |" for r in b[2]]))
            elif b[0] == "img":
                out.append(f"![{b[2]}]({b[1]})\n\n*{b[2]}*")
        return "\n\n".join(out) + "\n"

    def html(self, folder: Path, title: str) -> str:
        e = html.escape
        out = [f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
               f"<title>{e(title)}</title><style>"
               "body{font-family:system-ui,sans-serif;max-width:1000px;margin:2em auto;"
               "padding:0 1em;line-height:1.45;color:#222}"
               "table{border-collapse:collapse;margin:1em 0;font-size:0.88em}"
               "th,td{border:1px solid #bbb;padding:3px 7px;text-align:right}"
               "th{background:#eee}td:first-child{text-align:left}"
               "figure{margin:1.5em 0}img{max-width:100%}figcaption{font-style:italic;"
               "color:#555}code{background:#f4f4f4;padding:0 3px}</style></head><body>"]
        for b in self.blocks:
            if b[0] == "h":
                out.append(f"<h{b[1]}>{e(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                out.append(f"<p>{_inline(b[1])}</p>")
            elif b[0] == "ul":
                out.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b[1]) + "</ul>")
            elif b[0] == "table":
                head = "".join(f"<th>{_inline(c)}</th>" for c in b[1])
                body = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>"
                               for r in b[2])
                out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
            elif b[0] == "img":
                data = base64.b64encode((folder / b[1]).read_bytes()).decode("ascii")
                out.append(f"<figure><img alt=\"{e(b[2])}\" src=\"data:image/png;base64,{data}\">"
                           f"<figcaption>{e(b[2])}</figcaption></figure>")
        out.append("</body></html>\n")
        return "\n".join(out)


def _inline(text: str) -> str:
    # The only Markdown used inline: `code` and **bold**.
    parts = html.escape(text).split("`")
    s = "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
    parts = s.split("**")
    return "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))


# -- content -----------------------------------------------------------------------------
def _label(m: str) -> str:
    from ..plots.experiments import label

    return label(m)


def _rows(result: ReproduceResult, exp: str) -> list[dict[str, Any]]:
    return [s for s in result.summary if s["experiment"] == exp]


def _by(result: ReproduceResult, exp: str) -> dict[tuple, dict[str, Any]]:
    return {(s["x"], s["method"]): s for s in _rows(result, exp)}


def _xs(result: ReproduceResult, exp: str) -> list:
    return list(dict.fromkeys(s["x"] for s in _rows(result, exp)))


def _sweep_table(doc: _Doc, result: ReproduceResult, exp: str, xname: str) -> None:
    by = _by(result, exp)
    paper_methods = [m for m in PAPER_RMS[exp]]
    header = [xname, "floor, px"] + [f"{_label(m)} (× floor)" for m in result.methods] + \
             [f"{_label(m)} paper (× floor)" for m in paper_methods]
    rows = []
    for x in _xs(result, exp):
        any_row = by[(x, result.methods[0])]
        fl = any_row["floor_px"]
        r = [_fmt(x, 2) if exp == "noise" else str(int(x)), _fmt(fl)]
        for m in result.methods:
            s = by.get((x, m))
            r.append(f"{_fmt(s['rms_px'])} ({s['rms_over_floor']:.3f})" if s else "—")
        for m in paper_methods:
            key = round(x, 2) if exp == "noise" else int(x)
            v = PAPER_RMS[exp][m].get(key)
            r.append(f"{v:.3f} ({v / fl:.2f})" if v is not None else "—")
        rows.append(r)
    doc.table(header, rows)


def headline_check(result: ReproduceResult) -> dict[str, Any]:
    """How the headline method's sweeps sit against the floor.

    Returns ``worst`` (largest |RMS/floor − 1| over both sweeps), ``where`` (experiment, x),
    ``within`` (worst ≤ :data:`FLOOR_TOLERANCE`), ``ratio_sd`` (sampling sd of the ratio at
    that point), and ``points`` (all (experiment, x, ratio)).
    """
    pts = [(s["experiment"], s["x"], s["rms_over_floor"], s["ratio_sd"], s["cv_over_floor"],
            s["cv_ratio_sd"])
           for s in result.summary if s["method"] == result.headline
           and s["experiment"] in ("noise", "size")]
    if not pts:
        return {"worst": math.nan, "where": None, "within": False, "ratio_sd": math.nan,
                "points": [], "cv_worst": math.nan, "cv_where": None, "cv_within": False,
                "cv_ratio_sd": math.nan}
    # NaN points (a method that failed everywhere) count as the worst, not as within.
    dist = lambda v: abs(v - 1) if math.isfinite(v) else math.inf  # noqa: E731
    e, x, r, sd, _, _ = max(pts, key=lambda p: dist(p[2]))
    ce, cx, _, _, cr, csd = max(pts, key=lambda p: dist(p[4]))
    # Below MIN_JUDGED_TRIALS the empirical sd of the control variate is itself unreliable:
    # its verdict is "not judged" (None), not a pass.
    judged = result.trials >= MIN_JUDGED_TRIALS
    return {"worst": dist(r), "where": (e, x), "within": dist(r) <= FLOOR_TOLERANCE,
            "ratio_sd": sd, "points": [(p[0], p[1], p[2]) for p in pts],
            "cv_worst": dist(cr), "cv_where": (ce, cx),
            "cv_within": (dist(cr) <= FLOOR_TOLERANCE) if judged else None,
            "cv_ratio_sd": csd}


def _reading(result: ReproduceResult) -> list[str]:
    """Short, number-driven reading of where we and the paper differ, and why."""
    out = []
    hc = headline_check(result)
    head = _label(result.headline)
    if hc["where"] is not None:
        e, x = hc["where"]
        verdict = ("lies within {t:.0%} of the floor at every point of both sweeps" if
                   hc["within"] else "is NOT within {t:.0%} of the floor at every point of "
                   "both sweeps").format(t=FLOOR_TOLERANCE)
        opt = max((s["rms_over_optimum"] for s in result.summary
                   if s["method"] == result.headline and s["experiment"] in ("noise", "size")),
                  default=math.nan)
        out.append(f"{head} {verdict}: the worst point is {e} = {x:g}, {hc['worst']:.2%} "
                   f"from it, where sampling alone gives the {result.trials}-trial mean a "
                   f"standard deviation of {hc['ratio_sd']:.2%}. Against each data set's own "
                   f"least-squares optimum (no sampling noise in that comparison) its RMS is "
                   f"at most {opt:.5f}× the optimum's"
                   + (f", so the gap is the sampling of the {result.trials} data sets "
                      f"({hc['worst'] / hc['ratio_sd']:.1f} standard deviations), not the "
                      "method." if not hc["within"] and opt <= 1.001 else "."))
        ce, cx = hc["cv_where"]
        out.append(f"The floor is an expectation, so the fairer comparison removes the sampling "
                   f"of the {result.trials} data sets with a control variate (the simulated "
                   f"noise's own mean square, whose expectation 2σ² is known exactly; unbiased, "
                   f"see the method notes): this estimate of {head}'s expected RMS "
                   + {True: "lies", False: "does NOT lie",
                      None: f"(not judged below {MIN_JUDGED_TRIALS} trials) would lie"
                      if hc["cv_worst"] <= FLOOR_TOLERANCE else
                      f"(not judged below {MIN_JUDGED_TRIALS} trials) would not lie"}[hc["cv_within"]]
                   + f" within {FLOOR_TOLERANCE:.0%} of the floor at every point; its worst point "
                   f"is {ce} = {cx:g}, {hc['cv_worst']:.2%} from it (standard deviation "
                   f"{hc['cv_ratio_sd']:.2%}).")
    noise = _by(result, "noise")
    xs = _xs(result, "noise")
    if xs:
        lo = noise[(xs[0], result.methods[0])]["floor_px"]
        hi = noise[(xs[-1], result.methods[0])]["floor_px"]
        pw = PAPER_RMS["noise"]["woa-lm"]
        sd30 = 0.5 * math.sqrt(2.0 / ((2 * 197 - 10) * 30))  # the paper's 30 trials
        out.append(f"The paper's WOA-LM is {pw[0.02] / lo:.2f}× the floor at σ = 0.02 px "
                   f"({pw[0.02]:.3f} against {lo:.4f} px) but {pw[0.14] / hi:.3f}× at "
                   f"σ = 0.14 px ({pw[0.14]:.3f} against {hi:.4f}). A fit at the least-squares "
                   f"optimum cannot lie below the floor on average (30 trials allow about "
                   f"±{sd30:.1%} at 197 points, one standard deviation). Far above it at low "
                   "noise and at it at high noise is consistent with a fit that stops short "
                   "by a roughly fixed amount, as LM stopped at a relative change of the "
                   "objective of 0.01 (the paper's ε, MODEL.md §7) does.")
    size = _by(result, "size")
    xs = _xs(result, "size")
    if len(xs) >= 2:
        f0 = size[(xs[0], result.methods[0])]["floor_px"]
        f1 = size[(xs[-1], result.methods[0])]["floor_px"]
        out.append(f"Data size: the floor σ√((2N−P)/N) *rises* from {f0:.4f} px at N = "
                   f"{int(xs[0])} to {f1:.4f} px at N = {int(xs[-1])} (fewer of the residuals "
                   "are absorbed by the 10 parameters), while every curve of the paper falls "
                   "(WOA-LM 0.078 → 0.063 px, 1.44× → 1.13× the floor). Falling reprojection "
                   "RMS with more data is the signature of a fit that stops short by an amount "
                   "that shrinks with N, not of the optimum. What does fall with N at the "
                   "optimum is the model error (see its figure: the Cramér-Rao limit falls "
                   "about as 1/√N).")
    for m in result.methods:
        if m == result.headline or m not in _WHY:
            continue
        rows = [s for s in result.summary if s["method"] == m
                and s["experiment"] in ("noise", "size")]
        if not rows:
            continue
        worst = max(rows, key=lambda s: s["rms_over_floor"])
        opt = max(rows, key=lambda s: s["rms_over_optimum"])
        me = max(rows, key=lambda s: s["model_error_over_crb"])
        # Judged against each data set's own optimum: the floor comparison carries sampling.
        short = opt["rms_over_optimum"] > SUCCESS_TOLERANCE
        out.append(f"{_label(m)}: RMS up to {opt['rms_over_optimum']:.4g}× the same data "
                   f"set's optimum ({opt['experiment']} = {opt['x']:g}) and "
                   f"{worst['rms_over_floor']:.3g}× the floor; model error up to "
                   f"{me['model_error_over_crb']:.3g}× its Cramér-Rao limit"
                   + (f"; {_WHY[m]}." if short else
                      f", so it reaches the optimum (within {SUCCESS_TOLERANCE - 1:.0%})."))
    guess = _rows(result, "guess")
    if guess:
        parts = []
        for m in result.methods:
            g = [s for s in guess if s["method"] == m]
            ok = [s["x"] for s in g if s["success_rate"] >= 0.9]
            if g and g[0]["success_rate"] < 0.9:
                parts.append(f"{_label(m)} does not reach the optimum even from the truth "
                             f"({g[0]['success_rate']:.0%} of trials), so its failures are not "
                             "about the start")
            elif len(ok) == len(g):
                parts.append(f"{_label(m)} reaches the optimum in at least 90 % of trials from every "
                             f"start tried, up to {g[-1]['x']:g} (anywhere in the box)")
            else:
                first_bad = next(s["x"] for s in g if s["success_rate"] < 0.9)
                parts.append(f"{_label(m)} drops below 90 % from a guess error of "
                             f"{first_bad:g}")
        out.append("Initial guess: " + "; ".join(parts) + ". The paper's case for WOA-LM is "
                   "that LM depends on its start; where LM reaches the optimum from anywhere in "
                   "the box, that dependence does not show on this problem.")
    t2 = {s["method"]: s for s in _rows(result, "table2")}
    if t2:
        any_row = next(iter(t2.values()))
        out.append(f"Table 2: our lab-like data are simulated at {TABLE2_FRAME_NOISE_PX:g} px "
                   f"per frame, averaged over 30 frames; that level was chosen so that the "
                   f"floor ({any_row['floor_px']:.4f} px) is what the paper's 0.039 px would "
                   "be at the optimum, so the WOA-LM row agrees by construction. Real data add "
                   "what a simulation lacks (turntable angle errors, centroid bias, "
                   "non-Gaussian noise), which only raises the RMS.")
    return out


def build_report(result: ReproduceResult, figures: dict[str, str]) -> _Doc:
    """The report as blocks; ``figures`` maps figure file names to captions."""
    from .._version import __version__

    doc = _Doc()
    doc.h(1, "starcal reproduce: the paper's experiments beside the statistical floor")
    doc.p(f"starcal {__version__}; {result.trials} trials per point, seed {result.seed}, "
          f"methods {', '.join(_label(m) for m in result.methods)}; the trials took "
          f"{result.elapsed_s:.1f} s on {result.workers} worker(s). Every number is measured "
          "here; the paper's are from its text (MODEL.md §6), which gives only the end points "
          "of each curve.")
    notes = list(result.notes)
    fails = result.failures()
    if fails:
        notes.append(f"**{len(fails)} calibration(s) raised an error** and are left out of the "
                     f"means; the first: {fails[0]['method']}: {fails[0]['error']}")
    if notes:
        doc.bullets(notes)
    doc.p("**Reading the numbers.** RMS is the reprojection RMS (MODEL.md §5), the quadratic "
          "mean over the trials (whose expectation at the least-squares optimum is exactly the "
          "floor σ√((2N−P)/N), P = 10). × floor is that RMS over the floor: 1 means the "
          "optimum, more means stopped short, less is impossible on average. Model error is "
          "the RMS distance between the calibrated and the true model's pixels over 1024 "
          "directions covering the detector; its limit is the Cramér-Rao bound "
          "√(trace(G cov Gᵀ)/n) with cov = σ²(JᵀJ)⁻¹.")
    doc.h(2, "Reading: where we and the paper differ, and why")
    doc.bullets(_reading(result))

    if _rows(result, "noise"):
        doc.h(2, "Noise sweep (paper Fig. 5): 197 points")
        _sweep_table(doc, result, "noise", "σ, px")
        doc.figure("fig5_noise.png", figures["fig5_noise.png"])
    if _rows(result, "size"):
        doc.h(2, "Data-size sweep (paper Fig. 6): σ = 0.04 px")
        _sweep_table(doc, result, "size", "N")
        doc.figure("fig6_size.png", figures["fig6_size.png"])
    t2 = _rows(result, "table2")
    if t2:
        doc.h(2, "Lab-like comparison (paper Table 2)")
        doc.p(f"197 positions, {TABLE2_FRAME_NOISE_PX:g} px per frame, 30 frames averaged per "
              f"position (σ = {t2[0]['effective_noise_px']:.4f} px per averaged centroid), "
              f"{result.trials} data sets; floor {t2[0]['floor_px']:.4f} px.")
        rows = []
        for s in t2:
            pv = s["paper_rms_px"]
            rows.append([_label(s["method"]), f"{s['rms_px']:.4f} ± {_fmt(s['rms_sd_px'])}",
                         f"{s['rms_over_floor']:.3f}", _fmt(pv, 3),
                         _fmt(pv / s["floor_px"], 2) if pv else "—",
                         _fmt(s["model_error_px"]), _fmt(s["crb_px"]),
                         f"{s['converged_rate']:.0%}", _fmt(s["time_ms"], 1)])
        doc.table(["method", "RMS ± sd, px", "× floor", "paper, px", "paper × floor",
                   "model error, px", "Cramér-Rao, px", "converged", "median time, ms"], rows)
        doc.figure("table2.png", figures["table2.png"])
    if result.residual_map is not None:
        doc.h(2, "Residual map (paper Fig. 7)")
        doc.p(f"The first lab-like data set fitted by {_label(result.residual_map['method'])}: "
              "the residuals should look random in direction and size over the detector, as "
              "the paper's do.")
        doc.figure("fig7_residuals.png", figures["fig7_residuals.png"])
    if _rows(result, "noise") or _rows(result, "size"):
        doc.h(2, "Beyond the paper: model error against its Cramér-Rao limit")
        for exp, xname in (("noise", "σ, px"), ("size", "N")):
            by = _by(result, exp)
            if not by:
                continue
            rows = []
            for x in _xs(result, exp):
                crb = by[(x, result.methods[0])]["crb_px"]
                r = [_fmt(x, 2) if exp == "noise" else str(int(x)), _fmt(crb, 5)]
                for m in result.methods:
                    s = by.get((x, m))
                    r.append(f"{s['model_error_px']:.5f} ({s['model_error_over_crb']:.2f})"
                             if s else "—")
                rows.append(r)
            doc.table([xname, "Cramér-Rao, px"] + [f"{_label(m)} (× limit)"
                                                   for m in result.methods], rows)
        doc.figure("model_error.png", figures["model_error.png"])
    g = _by(result, "guess")
    if g:
        doc.h(2, "Beyond the paper: success rate against the initial-guess error")
        doc.p(f"σ = {GUESS_NOISE_PX:g} px, 197 points. Each method starts from the truth moved "
              "by the stated fraction of each free parameter's bound half-width (uniformly, "
              "independently per parameter; 1 = anywhere in the search box). Success: an RMS "
              f"within {SUCCESS_TOLERANCE - 1:.0%} of the same data set's least-squares optimum "
              "(LM started at the truth). Methods that search the box rather than start from a "
              "guess should not depend on it.")
        rows = []
        for x in _xs(result, "guess"):
            rows.append([f"{x:g}"] + [f"{g[(x, m)]['success_rate']:.0%}"
                                      if (x, m) in g else "—" for m in result.methods])
        doc.table(["guess error"] + [_label(m) for m in result.methods], rows)
        doc.figure("success_rate.png", figures["success_rate.png"])
    doc.h(2, "Files")
    doc.bullets(["`trials.csv`: one row per trial and method (seeds, RMS, floor, optimum, model "
                 "error, convergence, time)", "`summary.csv`: the data behind every figure and "
                 "table, one row per experiment point and method"]
                + [f"`{f}`" for f in figures])
    return doc


_CAPTIONS = {
    "fig5_noise.png": "RMS against centroid noise; dashed: the statistical floor; open markers: "
                      "the paper's reported end points. Below: RMS / floor with the ±2 % band.",
    "fig6_size.png": "RMS against the number of points at σ = 0.04 px; dashed: the floor; open "
                     "markers: the paper's end points. Below: RMS / floor with the ±2 % band.",
    "table2.png": "Lab-like comparison: our RMS (filled) beside the paper's (hatched); dashed: "
                  "the floor.",
    "fig7_residuals.png": "Residual vectors on the detector (scaled; the key gives the length).",
    "model_error.png": "Model error of each method; dashed: the Cramér-Rao limit.",
    "success_rate.png": "Share of trials reaching the optimum against the initial-guess error.",
}


#: The files of the reproduce folder that are not figures.
DATA_FILES = ("trials.csv", "summary.csv", "report.md", "report.html")
#: Present while a run replaces the files of an existing folder; removed when all are in place.
INCOMPLETE = "INCOMPLETE"
_INCOMPLETE_TEXT = ("This folder is INCOMPLETE: starcal reproduce stopped while it replaced the "
                    "files here,\nso some may be from the new run, some from an earlier one, "
                    "some missing.\nRun starcal reproduce again; this file is removed when a "
                    "run completes.\n")


def check_folder(out_dir: str | os.PathLike) -> None:
    """Refuse, before a run, an existing ``out_dir`` whose files of ours cannot be replaced.

    A file of ours (``trials.csv``, a figure, ...) that is a folder, device, FIFO or socket,
    or is read-only, would stop the replacing half-way.  Links are written through.

    Parameters
    ----------
    out_dir : path-like

    Raises
    ------
    InputError
        Naming ``--out`` and the file.
    """
    from ..plots.experiments import FIGURES

    out = Path(out_dir)
    if not out.is_dir():
        return
    for n in (*DATA_FILES, *FIGURES, INCOMPLETE):
        if os.path.lexists(out / n):
            try:
                output_target(out / n)
            except InputError as e:
                raise InputError(f"--out {out}: {e}") from None


def write_outputs(result: ReproduceResult, out_dir: str | os.PathLike) -> list[Path]:
    """Write the CSVs, figures and the Markdown and HTML reports into ``out_dir``.

    Figures that the result has no data for are left out.  Everything is first written into a
    hidden temporary folder (``.partial-*``, inside ``out_dir`` where it exists, else beside
    it), which an error or an interruption removes, leaving ``out_dir`` as it was.  Then a new
    ``out_dir`` is that folder, renamed into place; an existing one gets the file
    ``INCOMPLETE`` while its files are replaced (a few renames), loses the files of earlier
    runs that this run does not write (a figure of an experiment not run this time), and loses
    ``INCOMPLETE`` last.  Other files in ``out_dir`` are left alone.  Each file is replaced as
    :func:`starcal.io.atomic.atomic_path` replaces one (links written through, permission bits
    kept); see :func:`check_folder` for what is refused.

    Parameters
    ----------
    result : ReproduceResult
    out_dir : path-like

    Returns
    -------
    list of Path
        The files written, in ``out_dir``.
    """
    import shutil
    import tempfile

    from ..plots.experiments import FIGURES

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    existed = out.is_dir()
    try:
        if not existed:
            out.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=".partial-" if existed else f".{out.name}.partial-",
                                      dir=out if existed else out.parent))
        if not existed:  # it becomes out_dir: the mode mkdir would give, not mkdtemp's 0700
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(stage, 0o777 & ~umask)
    except OSError as e:
        raise InputError(f"--out {out}: cannot create the folder ({e.strerror})") from None
    try:
        names = _write_into(stage, result, FIGURES)
        if not existed and _rename_folder(stage, out):
            return [out / n for n in names]
        check_folder(out)  # again: nothing may stop the replacing half-way
        marker = out / INCOMPLETE
        write_text(marker, _INCOMPLETE_TEXT)
        pause_point("commit")
        for n in (*DATA_FILES, *FIGURES):
            if n not in names:
                (out / n).unlink(missing_ok=True)  # stale: it would contradict the report
        for n in names:
            with atomic_path(out / n) as tmp:  # a copy: a link's target may be elsewhere
                shutil.copyfile(stage / n, tmp)
        marker.unlink()
    except OSError as e:
        raise InputError(f"--out {out}: cannot write the results ({e.strerror or e})") from None
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return [out / n for n in names]


def _rename_folder(stage: Path, out: Path) -> bool:
    # The whole folder appears at once; False if something took the name meanwhile.
    try:
        os.rename(stage, out)
    except OSError:
        out.mkdir(exist_ok=True)
        return False
    return True


def _write_into(folder: Path, result: ReproduceResult, figure_makers) -> list[str]:
    names = []
    write_csv(folder / "trials.csv", result.rows, TRIAL_COLUMNS)
    write_csv(folder / "summary.csv", result.summary, SUMMARY_COLUMNS)
    names += ["trials.csv", "summary.csv"]
    pause_point("write")
    have = {s["experiment"] for s in result.summary}
    need = {"fig5_noise.png": "noise", "fig6_size.png": "size", "table2.png": "table2",
            "model_error.png": None, "success_rate.png": "guess"}
    figures = {}
    for name, draw in figure_makers.items():
        if name == "fig7_residuals.png":
            if result.residual_map is None:
                continue
        elif name == "model_error.png":
            if not have & {"noise", "size"}:
                continue
        elif need[name] not in have:
            continue
        draw(folder / name, result)
        figures[name] = _CAPTIONS[name]
        names.append(name)
    doc = build_report(result, figures)
    write_text(folder / "report.md", doc.markdown())
    write_text(folder / "report.html", doc.html(folder, "starcal reproduce"))
    names += ["report.md", "report.html"]
    return names


__all__ = ["DATA_FILES", "FLOOR_TOLERANCE", "INCOMPLETE", "SUMMARY_COLUMNS", "TRIAL_COLUMNS",
           "build_report", "check_folder", "headline_check", "write_csv", "write_outputs"]
