"""Options and printing shared by subcommands."""

from __future__ import annotations

import argparse
import math
import sys

from ..errors import InputError
from ..model.sensor import Sensor, parse_resolution


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default only where it has one and the help does not say it already."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default in (None, False, argparse.SUPPRESS) or "default" in text:
            return text
        return super()._get_help_string(action)


def positive_float(name: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r} is not a number") from None
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{name} must be a positive finite number, "
                                             f"got {text!r}")
        return v
    return parse


def add_sensor_options(p: argparse.ArgumentParser) -> None:
    d = Sensor()
    p.add_argument("--pixel-size", type=positive_float("--pixel-size"), default=None,
                   metavar="MM", help=f"pixel pitch in mm, square pixels "
                   f"(default {d.pixel_size_mm[0]:g}, the paper's)")
    p.add_argument("--resolution", default=None, metavar="WxH",
                   help=f"detector size in px (default {d.resolution_px[0]}x{d.resolution_px[1]})")
    p.add_argument("--focal-length", type=positive_float("--focal-length"), default=None,
                   metavar="MM", help=f"nominal (design) focal length in mm; starts the fit "
                   f"(default {d.focal_length_mm:g})")


def sensor_from_args(args) -> Sensor:
    d = Sensor()
    px = args.pixel_size if args.pixel_size is not None else d.pixel_size_mm[0]
    if px > 1.0:
        raise InputError(f"--pixel-size {px:g} mm makes no sense for a star sensor "
                         "(pixels are micrometres: e.g. 0.0055)")
    res = parse_resolution(args.resolution) if args.resolution else d.resolution_px
    f = args.focal_length if args.focal_length is not None else d.focal_length_mm
    return Sensor((px, px), res, f)


def warn(text: str) -> None:
    print(f"starcal: WARNING: {text}", file=sys.stderr)
