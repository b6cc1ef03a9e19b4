"""Night-sky calibration from plate-solver matches (issue 6).

The intrinsic model of :mod:`starcal.model.camera` in pixel units (f in px, Dx = Dy = 1) with
one attitude per image in place of the turntable and installation:

- :mod:`.data`: the matches CSV (``image,x_px,y_px,ra_deg,dec_deg[,mag]``) and RA/Dec vectors;
- :mod:`.problem`: :class:`SkyProblem`, a :class:`~starcal.lab.problem.LeastSquaresProblem`;
- :mod:`.init`: starting values (Kabsch/Wahba per image, f from the FOV or the star pairs);
- :mod:`.fit`: the joint fit :func:`fit_sky` and leave-one-image-out cross-validation;
- :mod:`.select`: which distortion terms the data support (CV and BIC);
- :mod:`.simulate`: simulated matches with known truth.
"""

from .data import SkyMatches, parse_matches_csv, radec_to_vector, read_matches_csv
from .fit import SkyFit, fit_sky, leave_one_image_out, model_free
from .init import initialise, kabsch
from .problem import SkyProblem
from .select import CANDIDATES, Selection, select_model
from .simulate import SkySimulation, simulate_sky

__all__ = ["CANDIDATES", "Selection", "SkyFit", "SkyMatches", "SkyProblem", "SkySimulation",
           "fit_sky", "initialise", "kabsch", "leave_one_image_out", "model_free",
           "parse_matches_csv", "radec_to_vector", "read_matches_csv", "select_model",
           "simulate_sky"]
