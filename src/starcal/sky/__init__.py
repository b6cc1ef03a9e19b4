"""Night-sky calibration from plate-solver matches.

The intrinsic model of :mod:`starcal.model.camera` in pixel units (f in px, Dx = Dy = 1) with
one attitude per image in place of the turntable and installation:

- :mod:`.data`: :class:`SkyMatches` (centroids and catalogue directions) and RA/Dec vectors;
  the files are read by :mod:`starcal.io.matches_csv` and :mod:`starcal.io.corr`;
- :mod:`.problem`: :class:`SkyProblem`, a :class:`~starcal.core.problem.CalibrationProblem`
  with a block structure (LM's Schur-complement path, :mod:`starcal.solvers.schur`);
- :mod:`.init`: starting values (Kabsch/Wahba per image, f from the FOV or the star pairs),
  vectorised over images;
- :mod:`.fit`: the joint fit :func:`fit_sky` and cross-validation by images (leave-one-image-out
  up to 20 images, K-fold by images above), through the same runner as the lab
  (:func:`starcal.core.runner.run`);
- :mod:`.apparent`: apparent places from the images' times and the site (astropy);
  :mod:`.refraction`: ``--refraction fit``;
- :mod:`.select`: which distortion terms the data support (CV and BIC);
- :mod:`.simulate`: simulated matches with known truth.
"""

from .data import SkyMatches, SkyOutlier, radec_to_vector, vector_to_radec
from .apparent import Site, Weather, apparent_places
from .fit import (check_sky_data, cross_validate_images, fit_from_start, fit_sky,
                  leave_one_image_out, model_free)
from ..model.rotations import kabsch
from .init import initialise
from .problem import SkyDetails, SkyProblem
from .select import CANDIDATES, Selection, select_model
from .simulate import SkySimulation, simulate_sky

__all__ = ["CANDIDATES", "Selection", "Site", "SkyDetails", "SkyMatches", "SkyOutlier",
           "SkyProblem", "SkySimulation", "Weather", "apparent_places", "check_sky_data",
           "cross_validate_images", "fit_from_start", "fit_sky", "initialise", "kabsch",
           "leave_one_image_out", "model_free", "radec_to_vector", "select_model", "simulate_sky",
           "vector_to_radec"]
