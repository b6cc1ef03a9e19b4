"""Camera (lens) models as records, taken by name everywhere (``--camera-model NAME``).

:data:`CAMERA_MODELS` maps each name to its :class:`~.record.CameraModel`; a new model is a
module of this package (its parameters, its NumPy functions and its compiled kernel) and one
line below.  ``tests/unit/test_cameras.py`` runs one suite over every registered model.
"""

from __future__ import annotations

from ...errors import InputError
from . import brown, brown3, kannala_brandt
from .record import PINHOLE, CameraModel

#: The registered models, by name.
CAMERA_MODELS: dict[str, CameraModel] = {m.name: m for m in (
    brown.MODEL,
    brown3.MODEL,
    kannala_brandt.MODEL,
)}
#: What a file without a ``"camera_model"`` key, and every command by default, uses.
DEFAULT_CAMERA_MODEL = "brown"


def get_camera_model(name: "str | CameraModel | None") -> CameraModel:
    """The record of model ``name`` (None: the default), or an :class:`InputError` listing the
    registered ones."""
    if isinstance(name, CameraModel):
        return name
    if name is None:
        name = DEFAULT_CAMERA_MODEL
    try:
        return CAMERA_MODELS[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown camera model {name!r}; expected one of "
                         f"{', '.join(CAMERA_MODELS)}") from None


def describe_models() -> str:
    """One line per registered model: its name, parameters and title."""
    return "\n".join(f"{m.name:16s} {', '.join(m.names):28s} {m.title}"
                     for m in CAMERA_MODELS.values())


__all__ = ["CAMERA_MODELS", "DEFAULT_CAMERA_MODEL", "PINHOLE", "CameraModel",
           "describe_models", "get_camera_model"]
