"""The paper's experiments (MODEL.md §6) and two beyond it, as library functions that return data.

- noise sweep (paper Fig. 5), data-size sweep (Fig. 6), a Table-2 style lab-like comparison
  and its residual map (Fig. 7);
- the model error of every fit against its Cramér-Rao limit (:mod:`.model_error`);
- the success rate of each method against the initial-guess error;
- the pointing-uncertainty maps against the errors of many calibrations (:mod:`.pointing`).

Quick use::

    from starcal.experiments import reproduce
    res = reproduce(trials=30, seed=0, workers=2)
    res.curve("noise", "lm")          # (σ values, RMS) of one curve
"""

from __future__ import annotations

from .model_error import ModelErrorGrid, grid_for_preset, layout_for
from .paper import DEFAULT_METHODS, PAPER_METHODS, PAPER_RMS, paper_value
from .reproduce import (EXPERIMENTS, GUESS_ERRORS, TABLE2_FRAME_NOISE_PX, ReproduceResult,
                        headline_method, plan, reproduce, resolve_methods, summarize)
from .runner import default_workers, run_tasks
from .trials import SUCCESS_TOLERANCE, Task, TaskResult, run_task

__all__ = [
    "DEFAULT_METHODS", "EXPERIMENTS", "GUESS_ERRORS", "ModelErrorGrid", "PAPER_METHODS",
    "PAPER_RMS", "ReproduceResult", "SUCCESS_TOLERANCE", "TABLE2_FRAME_NOISE_PX", "Task",
    "TaskResult", "default_workers", "grid_for_preset", "headline_method", "layout_for",
    "paper_value", "plan", "reproduce", "resolve_methods", "run_task", "run_tasks", "summarize",
]
