"""Night-sky calibration from plate-solver matches.

The intrinsic model of :mod:`starcal.model.camera` in pixel units (f in px, Dx = Dy = 1) with
one attitude per image in place of the turntable and installation:

- :mod:`.data`: :class:`SkyMatches` (centroids and catalogue directions) and RA/Dec vectors;
  the files are read by :mod:`starcal.io.matches_csv` and :mod:`starcal.io.corr`;
- :mod:`.problem`: :class:`SkyProblem`, a :class:`~starcal.core.problem.CalibrationProblem`;
- :mod:`.init`: starting values (Kabsch/Wahba per image, f from the FOV or the star pairs);
- :mod:`.fit`: the joint fit :func:`fit_sky` and leave-one-image-out cross-validation, through
  the same runner as the lab (:func:`starcal.core.runner.run`);
- :mod:`.select`: which distortion terms the data support (CV and BIC);
- :mod:`.simulate`: simulated matches with known truth.
"""

from .data import SkyMatches, SkyOutlier, radec_to_vector, vector_to_radec
from .fit import check_sky_data, fit_from_start, fit_sky, leave_one_image_out, model_free
from .init import initialise, kabsch
from .problem import SkyDetails, SkyProblem
from .select import CANDIDATES, Selection, select_model
from .simulate import SkySimulation, simulate_sky

__all__ = ["CANDIDATES", "Selection", "SkyDetails", "SkyMatches", "SkyOutlier", "SkyProblem",
           "SkySimulation", "check_sky_data", "fit_from_start", "fit_sky", "initialise", "kabsch",
           "leave_one_image_out", "model_free", "radec_to_vector", "select_model", "simulate_sky",
           "vector_to_radec"]
