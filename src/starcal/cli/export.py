"""``starcal export``: a calibration for OpenCV, FITS WCS (TAN-SIP) or tetra3.

Convert a calibration (JSON from starcal calibrate or calibrate-sky) into another tool's camera
model.  --to opencv: a JSON with camera_matrix (3x3), dist_coeffs [k1, k2, p1, p2, k3] and
image_size [w, h], exact for starcal's model (cv2.projectPoints of sensor-frame directions
with rvec = tvec = 0 gives starcal's pixels).  --to fits-sip --image NAME: a FITS header (a
.wcs file without data, like astrometry.net's) of one night-sky image's attitude, TAN-SIP,
pixels to ICRS, the SIP order the lowest that stays within 0.005 px over the detector; where
the calibration applied apparent places (--site with times: observed East-North-Up; times
only: geocentric apparent) or fitted the refraction, those corrections are undone at the
image's time, site and weather and the WCS is fitted to pixel -> ICRS samples over the
detector (the output says what was undone and the fit's errors).  --to tetra3: the field
of view and the single radial distortion term of tetra3 / cedar-solve closest to the model
(fov_estimate and distortion of solve_from_centroids), with the worst approximation error
over the detector printed.  Exit code 2 for bad input (nothing is written then), 3 for a
calibration marked "converged": false (unless --force).
"""

from __future__ import annotations

from ..errors import InputError
from ..io.atomic import atomic_path
from ._names import EXPORT_TARGETS as TARGETS
from ._common import (add_command, add_force_option, add_temperature_option, check_outputs,
                      data_to_stdout, is_stdout, load_calibration, write_output)


def add_parser(sub) -> None:
    p = add_command(sub, "export", __doc__)
    p.add_argument("calibration", metavar="CALIB.json", help="calibration file")
    p.add_argument("--to", required=True, choices=TARGETS,
                   help="opencv: camera JSON; fits-sip: FITS WCS header of one night-sky "
                   "image; tetra3: FOV and distortion for tetra3 / cedar-solve")
    p.add_argument("--image", default=None, metavar="NAME",
                   help="--to fits-sip: the image whose attitude the WCS takes (a name in the "
                   "calibration's attitudes; may be left out when there is one image)")
    p.add_argument("-o", "--output", required=True, metavar="FILE",
                   help="file to write (- for standard output, except for the binary FITS of "
                   "fits-sip)")
    add_force_option(p, "export")
    add_temperature_option(p)
    p.set_defaults(run=run)


def run(args) -> int:
    from ..io.export import export_text, fits_sip_bytes

    if args.image is not None and args.to != "fits-sip":
        raise InputError(f"--image names a night-sky image for --to fits-sip; --to {args.to} "
                         "does not take it")
    if args.to == "fits-sip" and is_stdout(args.output):
        raise InputError("-o -: a FITS file is binary, not text for standard output; give a "
                         "file name such as NAME.wcs (./- names a file called '-')")
    check_outputs({"CALIB.json": args.calibration}, {"-o": args.output}, stdout=("-o",))
    cal = load_calibration(args.calibration, args.force, args.temperature_c)
    with data_to_stdout(is_stdout(args.output)) as out:
        if args.to == "fits-sip":
            data, what = fits_sip_bytes(cal, args.image)
            with atomic_path(args.output) as tmp:
                tmp.write_bytes(data)
        else:
            text, what = export_text(cal, args.to)
            write_output(args.output, text, out)
        print(what)
        if not is_stdout(args.output):
            print(f"wrote {args.output}")
    return 0


__all__ = ["add_parser", "run"]
