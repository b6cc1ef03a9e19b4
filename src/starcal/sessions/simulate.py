"""Simulated sessions: one camera on the turntable at several temperatures, remounted each
time, with a known thermal truth."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError
from ..lab.simulate import PRESETS, Simulation, simulate
from ..model.parameters import INSTALLATION, Parameters
from .data import Session, SessionsData

#: The remount: each session's installation angles scatter about the preset's by this (rad,
#: per angle, standard deviation): a sensor taken off and put back by hand, about 0.3°.
REMOUNT_SD_RAD = 0.005


@dataclass(frozen=True)
class SessionsSimulation:
    """Simulated sessions and their truth.

    Attributes
    ----------
    data : SessionsData
    sessions : tuple of Simulation
        Each session's own simulation (its truth: the camera at its temperature, its mount).
    truth : Parameters
        The camera at the reference temperature (the first session's mounting).
    slopes : mapping of str -> float
        The true thermal slope of each parameter, in its unit per deg C.
    reference_temperature_c : float
    """

    data: SessionsData
    sessions: tuple[Simulation, ...]
    truth: Parameters
    slopes: Mapping[str, float]
    reference_temperature_c: float


def simulate_sessions(temperatures_c: Sequence[float], *, slopes: Mapping[str, float] | None = None,
                      preset: str = "paper", n_points: int = 197, noise_px: float = 0.04,
                      n_frames: int = 1, remount_sd_rad: float = REMOUNT_SD_RAD,
                      reference_temperature_c: float | None = None,
                      seed: int | None = None) -> SessionsSimulation:
    """One turntable session per temperature, of one camera whose parameters are linear in
    temperature, remounted between sessions.

    Parameters
    ----------
    temperatures_c : sequence of float
        One session per entry, deg C.
    slopes : mapping of str -> float, optional
        ``dp/dT`` of camera parameters in their unit per deg C (MODEL.md names: f in mm, u0
        in px, ...); e.g. ``{"f": 35.042 * 18.5e-6, "u0": 0.01}`` (18.5 ppm/°C).
    preset, n_points, noise_px, n_frames
        As for :func:`starcal.lab.simulate.simulate`, for every session.
    remount_sd_rad : float
        Standard deviation of each session's installation angles about the preset's, rad.
    reference_temperature_c : float, optional
        Where the preset's values hold (default the mean temperature).
    seed : int, optional

    Returns
    -------
    SessionsSimulation
    """
    temps = [float(t) for t in temperatures_c]
    if not temps:
        raise InputError("no temperature: give one per session")
    if not all(math.isfinite(t) for t in temps):
        raise InputError("temperatures must be finite numbers, deg C")
    slopes = dict(slopes or {})
    _, values = PRESETS.get(preset, (None, None))
    if values is None:
        raise InputError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    bad = [n for n in slopes if n not in values or n in INSTALLATION]
    if bad:
        raise InputError(f"thermal slope of {bad[0]!r}: not a camera parameter of the preset")
    T0 = float(np.mean(temps)) if reference_temperature_c is None else reference_temperature_c
    rng = np.random.default_rng(seed)
    sims, sessions = [], []
    for k, T in enumerate(temps):
        truth = {n: values[n] + slopes.get(n, 0.0) * (T - T0) for n in values}
        if not truth["f"] > 0.5 * values["f"]:
            raise InputError(f"thermal slope of f {slopes['f']:g} mm/degC: at {T:g} deg C f "
                             f"would be {truth['f']:.6g} mm, under half its {values['f']:g} "
                             "(a slope of ppm per degC is 1e-6 f)")
        for n in INSTALLATION:
            truth[n] = values[n] + remount_sd_rad * rng.standard_normal()
        sim = simulate(preset, n_points=n_points, noise_px=noise_px, n_frames=n_frames,
                       truth=truth, seed=int(rng.integers(2**31)))
        name = f"session{k + 1}"
        sim = replace(sim, data=replace(sim.data, source=f"{name} (simulation)"))
        sims.append(sim)
        sessions.append(Session(name, sim.data, T))
    truth0 = sims[0].truth.replace(**{n: values[n] for n in values if n not in INSTALLATION})
    return SessionsSimulation(SessionsData(tuple(sessions)), tuple(sims), truth0, slopes, T0)


__all__ = ["REMOUNT_SD_RAD", "SessionsSimulation", "simulate_sessions"]
