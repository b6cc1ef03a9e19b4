"""``starcal apply``: pixels <-> unit vectors with a calibration.

Apply a calibration (JSON from starcal calibrate or calibrate-sky).  --to-vectors reads a CSV
with columns x_px,y_px (x the column, y the row, (0, 0) the centre of the top-left pixel) and
writes v1,v2,v3: unit directions in the sensor frame (boresight +z).  --to-pixels reads
v1,v2,v3 (any length, v3 > 0) and writes x_px,y_px.  Other columns (a star id, ...) are copied
through; an input that already has a column of the output (v1 for --to-vectors, x_px for
--to-pixels) is refused rather than given it twice.  Exit code 2 for bad input; nothing is
written then; 3 for a calibration marked "converged": false (unless --force).
"""

from __future__ import annotations

import csv
import io
import sys
from typing import TYPE_CHECKING

from ..errors import InputError
from ._common import (add_command, add_force_option, add_temperature_option, check_outputs,
                      is_stdout, load_calibration, warn, write_output)

if TYPE_CHECKING:
    import numpy as np

    from ..calibration import Calibration

PIXEL_COLUMNS = ("x_px", "y_px")
VECTOR_COLUMNS = ("v1", "v2", "v3")


def add_parser(sub) -> None:
    p = add_command(sub, "apply", __doc__)
    p.add_argument("calibration", metavar="CALIB.json", help="calibration file")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--to-vectors", metavar="PIXELS.csv", help="CSV with x_px,y_px")
    g.add_argument("--to-pixels", metavar="VECTORS.csv", help="CSV with v1,v2,v3")
    p.add_argument("-o", "--output", metavar="CSV",
                   help="CSV to write (default, or -: standard output)")
    add_force_option(p, "use")
    add_temperature_option(p)
    p.set_defaults(run=run)


def run(args) -> int:
    from ..io.table import read_text_file

    check_outputs({"CALIB.json": args.calibration, "--to-vectors": args.to_vectors,
                   "--to-pixels": args.to_pixels}, {"-o": args.output}, stdout=("-o",))
    cal = load_calibration(args.calibration, args.force, args.temperature_c)
    if args.to_vectors:
        text = to_vectors_csv(cal, read_text_file(args.to_vectors), args.to_vectors)
    else:
        text = to_pixels_csv(cal, read_text_file(args.to_pixels), args.to_pixels)
    write_output(args.output or "-", text)
    if args.output and not is_stdout(args.output):
        print(f"wrote {args.output}", file=sys.stderr)
    return 0


def _passthrough(header: list[str], cells: list[list[str]], numeric: tuple[str, ...]):
    keep = [j for j, h in enumerate(header) if h not in numeric]
    return [header[j] for j in keep], [[row[j] for j in keep] for row in cells]


def _format(names: list[str], kept: list[list[str]], cols: list[np.ndarray]) -> str:
    # Through the csv module: a copied cell may hold a comma or a quote ("M31, core").
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for i, row in enumerate(kept):
        w.writerow(row + [repr(float(c[i])) for c in cols])
    return buf.getvalue()


def to_vectors_csv(cal: Calibration, text: str, source: str) -> str:
    """The output CSV of ``--to-vectors`` for the text of a pixel CSV."""
    import numpy as np

    from ..io.table import parse_table

    header, values, lines, cells = parse_table(text, source, PIXEL_COLUMNS, other_columns=True,
                                               reserved=VECTOR_COLUMNS)
    x, y = values["x_px"], values["y_px"]
    V, ok = cal.unproject(x, y)
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        raise InputError(f"{source}, line {lines[i]}: pixel ({x[i]:g}, {y[i]:g}) lies where the "
                         f"distortion model cannot be inverted ({int((~ok).sum())} such "
                         "pixel(s)); is it on this sensor's detector?")
    off = ~cal.sensor.contains(x, y)
    if off.any():
        warn(f"{source}: {int(off.sum())} pixel(s) lie off the "
             f"{cal.sensor.resolution_px[0]}x{cal.sensor.resolution_px[1]} detector (first on "
             f"line {lines[int(np.flatnonzero(off)[0])]}); the distortion model is extrapolated")
    names, kept = _passthrough(header, cells, PIXEL_COLUMNS)
    return _format(names + list(VECTOR_COLUMNS), kept, [V[:, 0], V[:, 1], V[:, 2]])


def to_pixels_csv(cal: Calibration, text: str, source: str) -> str:
    """The output CSV of ``--to-pixels`` for the text of a vector CSV."""
    import numpy as np

    from ..io.table import parse_table

    header, values, lines, cells = parse_table(text, source, VECTOR_COLUMNS, other_columns=True,
                                               reserved=PIXEL_COLUMNS)
    V = np.column_stack([values[c] for c in VECTOR_COLUMNS])
    behind = np.flatnonzero(~(V[:, 2] > 0))
    if behind.size:
        i = int(behind[0])
        raise InputError(f"{source}, line {lines[i]}: v3 = {V[i, 2]:g}: the direction is not "
                         "in front of the sensor (v3 must be > 0)")
    # Only the direction counts: scale by the largest component so that neither tiny
    # (0, 0, 1e-320) nor huge (1e300, ...) vectors under- or overflow in the projection.
    xy = cal.vector_to_pixel(V / np.abs(V).max(axis=1, keepdims=True))
    lost = np.flatnonzero(~np.isfinite(xy).all(axis=1))
    if lost.size:  # nan or inf would be written as pixels otherwise
        i = int(lost[0])
        raise InputError(f"{source}, line {lines[i]}: direction ({V[i, 0]:g}, {V[i, 1]:g}, "
                         f"{V[i, 2]:g}) projects to no finite pixel: it is too far from the "
                         f"boresight ({lost.size} such direction(s))")
    off = ~cal.sensor.contains(xy[:, 0], xy[:, 1])
    if off.any():
        warn(f"{source}: {int(off.sum())} direction(s) fall off the detector (first on line "
             f"{lines[int(np.flatnonzero(off)[0])]}); their pixels are extrapolated")
    names, kept = _passthrough(header, cells, VECTOR_COLUMNS)
    return _format(names + list(PIXEL_COLUMNS), kept, [xy[:, 0], xy[:, 1]])
