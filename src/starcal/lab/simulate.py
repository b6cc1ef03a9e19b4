"""Simulated turntable sessions: known truth, stars spread evenly over the detector, noise.

The simulator works backwards from the detector: it lays out target pixels evenly, finds with
the *true* model the turntable angles that bring the star there, then adds Gaussian centroid
noise.  Everything random comes from one ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..model import camera, turntable
from ..model.cameras import get_camera_model
from ..model.parameters import EXTRINSIC, INDEX, Parameters
from ..model.sensor import Sensor
from .camera_problem import lab_problem
from .data import LabData

Array = NDArray[np.float64]

#: Named sensor set-ups.  ``paper``: MODEL.md §6 exactly as the paper writes it (including the
#: principal point near the corner of a 1024 px detector; φ3 is not given and is 0).
PRESETS: dict[str, tuple[Sensor, dict[str, float]]] = {
    "paper": (Sensor((5.5e-3, 5.5e-3), (1024, 1024), 35.042),
              {"f": 35.042, "u0": 988.0, "v0": 997.0, "q1": -3.957e-05, "q2": 6.731e-07,
               "p1": -4.012e-05, "p2": -3.544e-05, "phi1": -0.0032, "phi2": -4.598e-04,
               "phi3": 0.0}),
    # The same optics on the 2048 px detector the principal point suggests.
    "paper-2048": (Sensor((5.5e-3, 5.5e-3), (2048, 2048), 35.042),
                   {"f": 35.042, "u0": 988.0, "v0": 997.0, "q1": -3.957e-05, "q2": 6.731e-07,
                    "p1": -4.012e-05, "p2": -3.544e-05, "phi1": -0.0032, "phi2": -4.598e-04,
                    "phi3": 0.0}),
}


#: Peak memory of a simulation per position and per frame, measured (maximum resident set of
#: ``starcal simulate``, numpy 2.4): about 420 bytes a position (targets, undistortion, angles,
#: the averaged data and the CSV text) and 30 a frame (the frames and their noise draw), with
#: a margin.
BYTES_PER_POINT = 450
BYTES_PER_FRAME = 40
#: The share of the available memory a size may take before it is refused.
MEMORY_SHARE = 0.5
# Below this a simulation is not worth a look at /proc/meminfo.
_SMALL = 64 << 20


def simulation_bytes(n_points: int, n_frames: int = 1) -> int:
    """Memory a simulation of ``n_points`` positions × ``n_frames`` frames needs at its peak.

    Parameters
    ----------
    n_points, n_frames : int

    Returns
    -------
    int
        Bytes (an estimate with a margin; see :data:`BYTES_PER_POINT`).
    """
    return n_points * (BYTES_PER_POINT + n_frames * BYTES_PER_FRAME)


def available_memory() -> int | None:
    """Bytes of memory this process could still take, or None where that is unknown.

    ``MemAvailable`` of ``/proc/meminfo``, lowered to what a cgroup limit (v2 ``memory.max``,
    v1 ``memory.limit_in_bytes``) leaves; elsewhere the free physical pages.

    Returns
    -------
    int or None
    """
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (AttributeError, ValueError, OSError):
            return None
    for limit, usage in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                         ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                          "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            lim = int(Path(limit).read_text().split()[0])  # "max" (no limit) fails here
            used = int(Path(usage).read_text().split()[0])
        except (OSError, ValueError, IndexError):
            continue
        if lim < 1 << 60:  # v1 writes "no limit" as a number near 2**63
            avail = min(avail, max(0, lim - used))
    return avail


def memory_budget() -> int | None:
    """The bytes a size may take: :data:`MEMORY_SHARE` of :func:`available_memory` (or None)."""
    avail = available_memory()
    return None if avail is None else int(avail * MEMORY_SHARE)


def format_bytes(n: float) -> str:
    """``n`` bytes for a message: ``"3.2 GB"``, ``"410 MB"``."""
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.1f} {unit}" if n / size < 10 else f"{n / size:,.0f} {unit}"
    return f"{n:.0f} bytes"


def check_memory(what: str, need: int, per: str, fits: Callable[[int], str]) -> None:
    """Refuse, before any allocation, a size whose memory exceeds :func:`memory_budget`.

    Parameters
    ----------
    what : str
        The size as the user gave it, opening the message (``"--points 100000000"``).
    need : int
        Bytes the work would need.
    per : str
        How they were estimated (``"450 bytes per position"``).
    fits : callable(budget) -> str
        The largest size that fits ``budget`` bytes, for the message (``"24,000,000
        positions"``).

    Raises
    ------
    InputError
        Saying the need, the estimate, the memory available and the largest size that fits.
    """
    if need <= _SMALL:
        return
    budget = memory_budget()
    if budget is None or need <= budget:
        return
    raise InputError(f"{what}: would need about {format_bytes(need)} of memory ({per}); "
                     f"starcal takes at most {MEMORY_SHARE:.0%} of the "
                     f"{format_bytes(budget / MEMORY_SHARE)} available here, so at most "
                     f"{fits(budget)}")


@dataclass(frozen=True)
class Simulation:
    """A simulated session.

    Attributes
    ----------
    data : LabData
        One (frame-averaged) centroid per position.
    truth : Parameters
        The parameters the data were made with.
    sensor : Sensor
    noise_px : float
        Per-frame, per-axis centroid noise σ in px.
    true_xy : ndarray, shape (N, 2)
        Noise-free centroids in px (with the extra distortion and the S-curve, where
        simulated).
    frames : ndarray, shape (N, n_frames, 2)
        Every simulated frame's centroid in px.
    """

    data: LabData
    truth: Parameters
    sensor: Sensor
    noise_px: float
    true_xy: Array
    frames: Array


def grid_targets(sensor: Sensor, n_points: int, margin: float = 0.02) -> Array:
    """``n_points`` pixels spread evenly over the detector, row by row, left to right.

    Rows are as many as make the spacing about equal along both axes; the points are shared
    among the rows as evenly as possible and centred in their cells, keeping ``margin`` (a
    fraction of each side) clear of the edges.

    Returns
    -------
    ndarray, shape (n_points, 2)
        Column and row in px.
    """
    if n_points < 1:
        raise InputError(f"number of points must be at least 1, got {n_points}")
    w, h = sensor.resolution_px
    n_rows = max(1, min(n_points, round(math.sqrt(n_points * h / w))))
    counts = np.full(n_rows, n_points // n_rows)
    extra = n_points - counts.sum()
    # Spread the rows that get one more point evenly too.
    counts[np.linspace(0, n_rows - 1, extra).round().astype(int) if extra else []] += 1
    x0, x1 = -0.5 + margin * w, w - 0.5 - margin * w
    y0, y1 = -0.5 + margin * h, h - 0.5 - margin * h
    out = []
    for i, c in enumerate(counts):
        y = y0 + (i + 0.5) / n_rows * (y1 - y0)
        xs = x0 + (np.arange(c) + 0.5) / c * (x1 - x0)
        out.append(np.column_stack([xs, np.full(c, y)]))
    return np.concatenate(out)


def angles_for_pixels(truth: Parameters, xy: Array) -> tuple[Array, Array]:
    """Turntable angles (rad) that put the star on pixels ``xy`` (N, 2) under ``truth``."""
    if truth.camera_model == "brown":
        v = truth.values
        intr = [v[INDEX[n]] for n in camera.INTRINSIC_NAMES]
        un = camera.unproject(xy[:, 0], xy[:, 1], *intr)
        V, ok = un.V, un.converged
    else:
        V, ok = truth.unproject(xy[:, 0], xy[:, 1])
    if not np.all(ok):
        raise InputError("the true distortion cannot be inverted over the detector "
                         "(undistortion did not converge); the parameters are not plausible")
    R_mr = turntable.installation_rotation(truth["phi1"], truth["phi2"], truth["phi3"])
    w = V @ R_mr  # R_mrᵀ V, row-wise
    return turntable.angles_for_direction(w, truth["alpha"], truth["beta"])


def pixels_at_angles(truth: Parameters, sensor: Sensor, theta1: Array,
                     theta2: Array) -> Array:
    """Noise-free centroids (N, 2) px of the star at turntable angles (rad) under ``truth``.

    Raises
    ------
    InputError
        A position that puts the star behind the sensor or off the detector (naming the first,
        counted from 1, and how many).
    """
    if len(theta1) != len(theta2):
        raise InputError(f"{len(theta1)} theta1 but {len(theta2)} theta2 angles")
    zeros = np.zeros(len(theta1))
    prob = lab_problem(LabData(theta1, theta2, zeros, zeros), truth.with_free(()),
                       sensor=sensor)
    xy = prob.predict(truth.values).T
    off = ~(np.isfinite(xy).all(axis=1) & sensor.contains(xy[:, 0], xy[:, 1]))
    if off.any():
        i = int(np.flatnonzero(off)[0])
        where = (f"lands at ({xy[i, 0]:.1f}, {xy[i, 1]:.1f}) px, off the "
                 f"{sensor.resolution_px[0]}x{sensor.resolution_px[1]} detector"
                 if np.isfinite(xy[i]).all() else "is behind the sensor")
        raise InputError(f"{int(off.sum())} of {len(xy)} turntable positions miss the detector "
                         f"under the true parameters: the star of position #{i + 1} "
                         f"({math.degrees(theta1[i]):.6g}, {math.degrees(theta2[i]):.6g}) deg "
                         f"{where}")
    return xy


def preset_truth(preset: str, sensor: Sensor, camera_model: str,
                 values: Mapping[str, float] | None = None) -> Parameters:
    """The true lab parameters of a preset for a pixel-unit camera model.

    Parameters
    ----------
    preset : str
        A key of :data:`PRESETS`.
    sensor : Sensor
        Its pixel size (square) converts the preset's mm values: ``f / Dx`` px, ``q1 Dx²``
        px⁻², ``q2 Dx⁴`` px⁻⁴, ``p1 Dx``, ``p2 Dx`` px⁻¹ (the terms the model shares with
        Brown; the others 0).
    camera_model : str
    values : mapping of str to float, optional
        Values by name (pixel units, angles in rad) replacing those.

    Returns
    -------
    Parameters
        Of :meth:`Parameters.for_lab_camera`; bounds widened to hold the values.
    """
    model = get_camera_model(camera_model)
    p = PRESETS[preset][1]
    dx = sensor.pixel_size_mm[0]
    scale = {"f": 1 / dx, "u0": 1.0, "v0": 1.0, "q1": dx ** 2, "q2": dx ** 4, "p1": dx,
             "p2": dx}
    v = {n: p[n] * scale[n] for n in model.names if n in p and n in scale}
    v.update({n: p[n] for n in EXTRINSIC if n in p})
    v.update(values or {})
    return Parameters.for_lab_camera(model, sensor, v)


#: The smooth extra distortion field (:func:`extra_distortion`): its two components before
#: scaling, on the detector's normalised coordinates u, v in [-1, 1].  Low order (one to one
#: and a half periods across the detector), and none of its terms is a Brown term (odd radial
#: powers, the tangential quadratics, a shift, a scale or a rotation): a fit of Brown plus the
#: mounting on noise-free data absorbs part of it all the same (a projection onto those
#: functions); what it leaves is the truth a low-frequency measurement is held against.
EXTRA_FIELD_TEXT = ("dx = sin(1.5 pi u) cos(pi v), dy = cos(pi u) sin(1.5 pi v + 0.7), "
                    "scaled to the stated RMS")


def _extra_field_raw(u: Array, v: Array) -> tuple[Array, Array]:
    return (np.sin(1.5 * np.pi * u) * np.cos(np.pi * v),
            np.cos(np.pi * u) * np.sin(1.5 * np.pi * v + 0.7))


def _normalised(xy: Array, resolution: tuple[int, int]) -> tuple[Array, Array]:
    w, h = resolution
    return 2.0 * xy[..., 0] / (w - 1.0) - 1.0, 2.0 * xy[..., 1] / (h - 1.0) - 1.0


def extra_distortion(xy: ArrayLike, resolution: tuple[int, int], rms_px: float) -> Array:
    """A smooth distortion field the lens model cannot express, of a given RMS.

    The field is :data:`EXTRA_FIELD_TEXT` in the normalised coordinates ``u = 2x/(W−1) − 1``,
    ``v = 2y/(H−1) − 1`` (−1 and 1 at the first and last pixel centres), scaled so that
    ``sqrt(mean(dx² + dy²))`` over the detector (a 201 x 201 grid of pixel positions) is
    ``rms_px`` (the RMS of MODEL.md §5: both axes together).  Deterministic: no seed needed.

    Parameters
    ----------
    xy : array_like, shape (N, 2)
        Pixels (column, row), px.
    resolution : (int, int)
        Detector (width, height), px.
    rms_px : float
        RMS of the field over the detector, px.

    Returns
    -------
    ndarray, shape (N, 2)
        The displacement (dx, dy) to add at each pixel, px.
    """
    xy = np.asarray(xy, dtype=float)
    g = np.linspace(-1.0, 1.0, 201)
    U, V = np.meshgrid(g, g)
    gx, gy = _extra_field_raw(U, V)
    scale = rms_px / math.sqrt(float(np.mean(gx * gx + gy * gy)))
    dx, dy = _extra_field_raw(*_normalised(xy, resolution))
    return scale * np.stack([dx, dy], axis=-1)


def s_curve(xy: ArrayLike, amplitude_px: float) -> Array:
    """The centroid's S-curve: ``δ = A sin(2π φ)`` per axis, φ the sub-pixel phase.

    φ = x mod 1 (and y mod 1), 0 at a pixel's centre ((0, 0) is the centre of the top-left
    pixel, MODEL.md §8), so the error vanishes at the centre and at the edge between pixels
    and peaks a quarter of a pixel from the centre, as the centroid of a star image sampled
    by pixels does (Liebe 2002; Wei et al. 2013).

    Parameters
    ----------
    xy : array_like, shape (N, 2)
        The star's true position on the detector, px.
    amplitude_px : float
        A, px.

    Returns
    -------
    ndarray, shape (N, 2)
        The centroid error (δx, δy) to add, px.
    """
    xy = np.asarray(xy, dtype=float)
    return amplitude_px * np.sin(2.0 * np.pi * np.mod(xy, 1.0))


def simulate(preset: str = "paper", *, n_points: int = 197, noise_px: float = 0.0,
             n_frames: int = 1, seed: int | None = None, sensor: Sensor | None = None,
             truth: Mapping[str, float] | Parameters | None = None,
             targets: Array | None = None,
             angles: tuple[Array, Array] | None = None,
             camera_model: str | None = None, s_curve_px: float = 0.0,
             extra_distortion_rms_px: float = 0.0) -> Simulation:
    """Simulate a turntable session.

    Parameters
    ----------
    preset : str
        A key of :data:`PRESETS`; ``sensor`` and ``truth`` override its parts.
    n_points : int
        Turntable positions (ignored when ``targets`` is given).
    noise_px : float
        Gaussian centroid noise σ per frame and axis, px.
    n_frames : int
        Frames per position; the data hold their mean.
    seed : int or None
        Seed of ``numpy.random.default_rng``.
    sensor : Sensor, optional
    truth : mapping or Parameters, optional
        True parameter values by name (missing ones from the preset): MODEL.md's for Brown,
        the camera model's (pixel units) and the angles otherwise.
    targets : ndarray, shape (N, 2), optional
        Noise-free pixels to aim at instead of the even grid.
    angles : (ndarray, ndarray), each shape (N,), optional
        Turntable angles (θ1, θ2) in rad to use as they are (a planned session, see
        :mod:`starcal.lab.plan`); the true model says where the star lands.  Excludes
        ``targets``.
    camera_model : str, optional
        The true lens model (default Brown, MODEL.md §3 in mm).  Another model's truth is
        :func:`preset_truth`: the preset's f in px, principal point and angles, and the
        distortion terms it shares with Brown converted to pixel units (brown3's q1, q2, p1,
        p2; q3 and a fisheye's terms 0 unless ``truth`` gives them).
    s_curve_px : float
        Amplitude A (px) of the centroid's S-curve (:func:`s_curve`) added to every frame's
        centroid: ``A sin(2π φ)`` per axis at the star's true position.  0: none.
    extra_distortion_rms_px : float
        RMS (px, both axes together) of a smooth distortion field the lens model cannot
        express (:func:`extra_distortion`), moving where the star lands.  0: none.

    Returns
    -------
    Simulation
    """
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    if not (math.isfinite(noise_px) and noise_px >= 0):
        raise InputError(f"noise must be a finite value >= 0 px, got {noise_px!r}")
    if n_frames < 1:
        raise InputError(f"frames per position must be at least 1, got {n_frames}")
    if targets is not None and angles is not None:
        raise InputError("give the targets or the turntable angles of a simulation, not both")
    for name, v in (("S-curve amplitude", s_curve_px),
                    ("extra distortion RMS", extra_distortion_rms_px)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                math.isfinite(v) and v >= 0):
            raise InputError(f"{name} must be a finite value >= 0 px, got {v!r}")
    n = n_points if targets is None and angles is None else len(
        targets if targets is not None else angles[0])
    per = BYTES_PER_POINT + n_frames * BYTES_PER_FRAME
    check_memory(f"{n} positions of {n_frames} frame(s)", simulation_bytes(n, n_frames),
                 f"about {per:,} bytes per position", lambda b: f"{b // per:,} positions")
    p_sensor, p_values = PRESETS[preset]
    sensor = sensor or p_sensor
    if isinstance(truth, Parameters):
        true_params = truth
    elif get_camera_model(camera_model).name != "brown":
        true_params = preset_truth(preset, sensor, camera_model, truth)
    else:
        values = dict(p_values)
        values["Dx"], values["Dy"] = sensor.pixel_size_mm
        values.update(truth or {})
        true_params = Parameters.from_dict(sensor, values)
    if angles is not None:
        theta1, theta2 = (np.asarray(a, dtype=float).ravel() for a in angles)
        xy_true = pixels_at_angles(true_params, sensor, theta1, theta2)
    else:
        xy_true = (grid_targets(sensor, n_points) if targets is None
                   else np.asarray(targets, float))
        theta1, theta2 = angles_for_pixels(true_params, xy_true)
    if extra_distortion_rms_px:
        # The optics put the star elsewhere than the lens model says: the turntable angles stay.
        xy_true = xy_true + extra_distortion(xy_true, sensor.resolution_px,
                                             extra_distortion_rms_px)
    if s_curve_px:
        xy_true = xy_true + s_curve(xy_true, s_curve_px)  # the centroid's error at that spot
    rng = np.random.default_rng(seed)
    frames = xy_true[:, None, :] + noise_px * rng.standard_normal((len(xy_true), n_frames, 2))
    mean = frames.mean(axis=1)
    data = LabData(theta1, theta2, mean[:, 0], mean[:, 1],
                   n_frames=np.full(len(xy_true), n_frames), source="simulation")
    return Simulation(data, true_params, sensor, float(noise_px), xy_true, frames)
