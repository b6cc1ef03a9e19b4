"""Laboratory CSV files (MODEL.md §8).

One row per turntable position, header required, ``#`` lines are comments::

    theta1_deg,theta2_deg,x_px,y_px[,sigma_px][,n_frames]

With a ``position`` column each row is one frame: the frames of a position are averaged, and
the position's centroid σ is estimated from their scatter (``σ_mean = s / sqrt(n)``, ``s`` the
per-axis sample standard deviation pooled over x and y, ``2(n − 1)`` degrees of freedom),
each ``s²`` first shrunk towards the positions' common variance as far as the data say their
noise is common (:func:`moderated_variances`: with few frames per position a raw ``s`` is too
noisy to weight by).  A position with a single frame has no scatter of its own: it gets the
common per-frame σ.  Where the frames carry ``sigma_px`` (the per-frame σ), the
mean's σ is ``rms(sigma_px) / sqrt(n)`` instead.  :func:`~starcal.lab.fit.calibrate` weights
each position by ``1/σ``.  Every problem is reported as an :class:`~starcal.errors.InputError`
naming the file and line.

:func:`~starcal.io.table.parse_table` (the generic reader of numeric CSV tables, shared with
``starcal apply`` and the night-sky reader) does the reading.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..lab.data import LabData
from ..errors import InputError
from .atomic import write_text
from .table import (comment_temperatures, one_temperature, parse_table,  # noqa: F401
                    read_text_file)  # parse_table, read_text_file re-exported: they lived here

REQUIRED = ("theta1_deg", "theta2_deg", "x_px", "y_px")
OPTIONAL = ("sigma_px", "n_frames", "position", "temperature_c")

#: A positions file (``starcal plan``'s output, ``starcal simulate --positions``' input): the
#: turntable angles to measure at, and where the star lands at the nominal values.
POSITIONS = ("theta1_deg", "theta2_deg")
POSITION_TARGETS = ("target_x_px", "target_y_px")


#: Frames of one position whose scatter is below this fraction of their centroid's magnitude
#: (px) are identical: 1e-9 px at 1000 px, far below any real scatter and far above the
#: rounding of their mean (about 1e-13 px).
IDENTICAL_FRAMES_REL = 1e-12


def moderated_variances(s2: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Each position's variance shrunk towards the positions' common one (empirical Bayes).

    A variance from a few frames is so uncertain (2 frames: χ² with 2 degrees of freedom) that
    weighting by its inverse square root wrecks a fit and makes its stderr too small (z-RMS
    2.8 at 2 frames per position, measured).  Smyth's moderated variance (Stat. Appl. Genet.
    Mol. Biol. 3, 2004): the true variances are taken as drawn from a scaled inverse χ² with
    ``d0`` degrees of freedom about ``s0²``, both estimated from ``z = log s2`` (its sampling
    mean and spread, digamma and trigamma of ``nu / 2``, taken off); each position gets
    ``(d0 s0² + nu s2) / (d0 + nu)``.  Where the spread of ``z`` is no more than sampling
    explains (``d0`` infinite: one noise for all) every position gets the common variance;
    with many frames per position, real differences survive.

    Robust to a few wild positions (a stray frame): ``z``'s extreme 1 % at either end (at least
    one position each, from 10 positions up) are pulled in to the next value before its mean and
    spread are taken, so that one position 1000× noisier neither drags the common variance
    (the plain pooled variance would take it up 10,000× at 100 positions) nor turns the
    shrinkage off for the others.

    Parameters
    ----------
    s2 : ndarray, shape (M,)
        Sample variances (NaN where ``nu`` is 0).
    nu : ndarray of int, shape (M,)
        Their degrees of freedom (0 for a position of one frame: it gets the common variance,
        the prior's mean).

    Returns
    -------
    ndarray, shape (M,)
    """
    from scipy import optimize, special

    have = nu > 0
    if have.sum() < 3:  # too few to estimate a spread of the variances: pool them
        return np.full(s2.shape, float(np.sum(s2[have] * nu[have]) / np.sum(nu[have])))
    h = nu[have] / 2.0
    z = np.log(s2[have]) - special.digamma(h) + np.log(h)  # unbiased for log σ²
    m = z.size
    if m >= 10:
        k = int(np.ceil(0.01 * m))
        lo, hi = np.sort(z)[[k, m - 1 - k]]
        z = np.clip(z, lo, hi)
    excess = float(np.var(z, ddof=1) - np.mean(special.polygamma(1, h)))
    # trigamma(t) = excess has its root in t < 1e12 only where excess > trigamma(1e12).
    if not excess > float(special.polygamma(1, 1e12)):
        return np.full(s2.shape, float(np.exp(z.mean())))
    half = optimize.brentq(lambda t: float(special.polygamma(1, t)) - excess, 1e-8, 1e12,
                           xtol=1e-12, rtol=1e-10)
    d0 = 2.0 * half
    s0 = float(np.exp(z.mean() + special.digamma(half) - np.log(half)))
    out = np.empty(s2.shape)
    out[have] = (d0 * s0 + nu[have] * s2[have]) / (d0 + nu[have])
    # The prior's mean where it has one (d0 > 2), else its scale.
    out[~have] = s0 * d0 / (d0 - 2.0) if d0 > 2.0 else s0
    return out


def read_lab_csv(path: str | os.PathLike) -> LabData:
    """Read a laboratory CSV file.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    LabData
        Angles converted to rad; one entry per position (frames averaged).

    Raises
    ------
    InputError
        Missing or misspelt columns, non-numeric or non-finite cells, rows of the wrong length,
        non-positive ``sigma_px``, bad ``n_frames``, frames of one position at different angles.
    """
    return parse_lab_csv(read_text_file(path), str(Path(path)))


def read_lab_session(path: str | os.PathLike) -> tuple[LabData, float | None]:
    """A laboratory CSV file and the temperature of its session.

    The temperature (deg C) is a ``# temperature_c: 20.5`` comment line, or a
    ``temperature_c`` column with one value in every row; None where the file gives none.

    Raises
    ------
    InputError
        What :func:`read_lab_csv` refuses; naming the file and line: a temperature that is
        not a number above -273.15, two comment lines or rows that disagree, a comment and a
        column that disagree.
    """
    text = read_text_file(path)
    source = str(Path(path))
    return parse_lab_csv(text, source), lab_csv_temperature(text, source)


def lab_csv_temperature(text: str, source: str = "<text>") -> float | None:
    """The session temperature of a laboratory CSV's text (:func:`read_lab_session`)."""
    found = comment_temperatures(text, source)
    _, values, lines, _ = parse_table(text, source, REQUIRED, OPTIONAL)
    if "temperature_c" in values:
        col = values["temperature_c"]
        bad = np.flatnonzero(col != col[0])
        if bad.size:
            raise InputError(f"{source}, line {lines[bad[0]]}: temperature_c {col[bad[0]]:g} "
                             f"differs from the first row's {col[0]:g}; a file is one "
                             "session at one temperature (split it)")
        if not col[0] > -273.15:
            raise InputError(f"{source}, line {lines[0]}: temperature_c {col[0]:g} is below "
                             "absolute zero")
        found.append((int(lines[0]), float(col[0])))
    return one_temperature(found, source)


def parse_lab_csv(text: str, source: str = "<text>") -> LabData:
    """Parse the text of a laboratory CSV file; see :func:`read_lab_csv`."""
    _, values, lines, _ = parse_table(text, source, REQUIRED, OPTIONAL)
    if "sigma_px" in values:
        bad = np.flatnonzero(~(values["sigma_px"] > 0))
        if bad.size:
            raise InputError(f"{source}, line {lines[bad[0]]}: sigma_px must be > 0")
    if "n_frames" in values:
        nf = values["n_frames"]
        bad = np.flatnonzero((nf < 1) | (nf > 1e9) | (nf != np.round(nf)))
        if bad.size:
            raise InputError(f"{source}, line {lines[bad[0]]}: n_frames must be a whole "
                             "number from 1 to 1e9")
    if "position" in values:
        return _average_frames(values, lines, source)
    return LabData(np.radians(values["theta1_deg"]), np.radians(values["theta2_deg"]),
                   values["x_px"], values["y_px"], values.get("sigma_px"),
                   values["n_frames"].astype(np.int64) if "n_frames" in values else None,
                   source, lines)


def _average_frames(values: dict[str, np.ndarray], lines: np.ndarray, source: str) -> LabData:
    pos = values["position"]
    keys, first, inverse, counts = np.unique(pos, return_index=True, return_inverse=True,
                                             return_counts=True)
    order = np.argsort(first)  # positions in file order
    n = len(keys)
    t1 = values["theta1_deg"]
    t2 = values["theta2_deg"]
    for k in range(n):
        members = np.flatnonzero(inverse == k)
        if np.ptp(t1[members]) > 1e-9 or np.ptp(t2[members]) > 1e-9:
            bad = members[np.argmax((t1[members] != t1[members[0]]) | (t2[members] != t2[members[0]]))]
            raise InputError(f"{source}, line {lines[bad]}: frame of position {keys[k]:g} at "
                             f"other turntable angles than line {lines[members[0]]}")
    sums = lambda a: np.bincount(inverse, weights=a, minlength=n)  # noqa: E731
    x = sums(values["x_px"]) / counts
    y = sums(values["y_px"]) / counts
    sigma = None
    if "sigma_px" in values:
        # Given per-frame σ: the mean of n frames has σ / sqrt(n) (rms of the given σ).
        # (scaled by each position's largest σ, so that huge values cannot overflow)
        big = np.zeros(n)
        np.maximum.at(big, inverse, values["sigma_px"])
        rel = values["sigma_px"] / big[inverse]
        sigma = big * np.sqrt(sums(rel * rel) / counts) / np.sqrt(counts)
    elif counts.max() >= 2:
        dx = values["x_px"] - x[inverse]
        dy = values["y_px"] - y[inverse]
        ss = sums(dx * dx + dy * dy)
        nu = 2 * (counts - 1)  # degrees of freedom of each position's scatter (x and y)
        with np.errstate(invalid="ignore", divide="ignore"):
            s2 = ss / nu  # per-frame variance, pooled over both axes
        # Frames identical but for the rounding of their mean: no scatter to estimate σ from.
        scale = np.maximum(np.abs(x), np.abs(y)) + 1.0
        flat = (counts >= 2) & ~(np.sqrt(s2) > IDENTICAL_FRAMES_REL * scale)
        if flat.any():
            k = int(np.flatnonzero(flat)[0])
            raise InputError(f"{source}, line {lines[first[k]]}: the frames of position "
                             f"{keys[k]:g} are identical, so their scatter gives no σ; give a "
                             "sigma_px column")
        sigma = np.sqrt(moderated_variances(s2, nu) / counts)
    sel = lambda a: None if a is None else a[order]  # noqa: E731
    return LabData(np.radians(t1[first][order]), np.radians(t2[first][order]), x[order],
                   y[order], sel(sigma), counts[order].astype(np.int64), source,
                   lines[first][order])


def format_lab_csv(data: LabData, comments: list[str] | None = None) -> str:
    """The text of a laboratory CSV file for ``data`` (angles in degrees, full precision)."""
    out = [f"# {c}" for c in (comments or [])]
    cols = list(REQUIRED) + (["sigma_px"] if data.sigma is not None else []) + (
        ["n_frames"] if data.n_frames is not None else [])
    out.append(",".join(cols))
    t1 = np.degrees(data.theta1)
    t2 = np.degrees(data.theta2)
    for i in range(len(data)):
        cells = [repr(float(t1[i])), repr(float(t2[i])), f"{data.x[i]:.10f}", f"{data.y[i]:.10f}"]
        if data.sigma is not None:
            cells.append(repr(float(data.sigma[i])))
        if data.n_frames is not None:
            cells.append(str(int(data.n_frames[i])))
        out.append(",".join(cells))
    return "\n".join(out) + "\n"


def write_lab_csv(path: str | os.PathLike, data: LabData, comments: list[str] | None = None) -> None:
    """Write ``data`` as a laboratory CSV file, atomically."""
    write_text(path, format_lab_csv(data, comments))


def format_frames_csv(theta1: np.ndarray, theta2: np.ndarray, frames: np.ndarray,
                      comments: list[str] | None = None) -> str:
    """Frame-level CSV (a ``position`` column): ``frames`` of shape (N, n_frames, 2) px."""
    out = [f"# {c}" for c in (comments or [])]
    out.append("position,theta1_deg,theta2_deg,x_px,y_px")
    t1 = np.degrees(theta1)
    t2 = np.degrees(theta2)
    for i in range(frames.shape[0]):
        a, b = repr(float(t1[i])), repr(float(t2[i]))
        for fx, fy in frames[i]:
            out.append(f"{i},{a},{b},{fx:.10f},{fy:.10f}")
    return "\n".join(out) + "\n"


def format_positions_csv(theta1: np.ndarray, theta2: np.ndarray, targets: np.ndarray,
                         comments: list[str] | None = None) -> str:
    """The text of a positions file: ``#`` comments, then
    ``theta1_deg,theta2_deg,target_x_px,target_y_px``.

    Parameters
    ----------
    theta1, theta2 : ndarray, shape (N,)
        Turntable angles, rad (written in degrees at full precision: what the turntable is set
        to).
    targets : ndarray, shape (N, 2)
        Where the star lands at the nominal values, px (for the operator to check).
    comments : list of str, optional
    """
    out = [f"# {c}" for c in (comments or [])]
    out.append(",".join(POSITIONS + POSITION_TARGETS))
    for a, b, (x, y) in zip(np.degrees(theta1), np.degrees(theta2), np.asarray(targets)):
        out.append(f"{float(a)!r},{float(b)!r},{x:.4f},{y:.4f}")
    return "\n".join(out) + "\n"


def read_positions_csv(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """The turntable angles (rad) of a positions file (columns theta1_deg, theta2_deg; others,
    such as the targets, are ignored).

    Raises
    ------
    InputError
        Naming the file (and line): missing columns, cells that are not finite numbers, angles
        beyond ±360°, a position given twice.
    """
    source = str(Path(path))
    _, values, lines, _ = parse_table(read_text_file(path), source, POSITIONS,
                                      other_columns=True)
    t1, t2 = values["theta1_deg"], values["theta2_deg"]
    for name, a in (("theta1_deg", t1), ("theta2_deg", t2)):
        bad = np.flatnonzero(np.abs(a) > 360.0)
        if bad.size:
            raise InputError(f"{source}, line {lines[bad[0]]}: {name} = {a[bad[0]]:g} is beyond "
                             "±360 deg")
    order = np.lexsort((t2, t1))
    same = np.flatnonzero((np.diff(t1[order]) == 0) & (np.diff(t2[order]) == 0))
    if same.size:
        i, j = sorted((order[same[0]], order[same[0] + 1]))
        raise InputError(f"{source}, line {lines[j]}: the same turntable position as line "
                         f"{lines[i]}")
    return np.radians(t1), np.radians(t2)
