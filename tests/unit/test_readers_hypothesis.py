"""Property-based tests: the lab CSV and sensor TOML readers, fed arbitrary text, either parse
or raise InputError (one line, naming the source) — never anything else."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from starcal.lab.data import LabData
from starcal.errors import InputError
from starcal.io.labcsv import OPTIONAL, REQUIRED, parse_lab_csv
from starcal.io.sensor_toml import SensorDescription, parse_sensor_toml

SETTINGS = settings(max_examples=300, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def _check_csv(text: str) -> None:
    try:
        d = parse_lab_csv(text, "h.csv")
    except InputError as e:
        msg = str(e)
        assert msg.startswith("h.csv") and "\n" not in msg, msg
        return
    assert isinstance(d, LabData) and len(d) >= 1
    for a in (d.theta1, d.theta2, d.x, d.y):
        assert a.shape == (len(d),) and np.isfinite(a).all()


@SETTINGS
@given(st.text())
def test_lab_csv_arbitrary_text(text):
    _check_csv(text)


_cell = st.one_of(
    st.integers(-5, 5).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["", " ", "nan", "inf", "-0", "1e400", "1_0", "0x10", "abc", "1,2", "#",
                     "\ufeff1", "٣", "1e-400", "  7 "]),
)


@st.composite
def _csv(draw):
    names = list(REQUIRED + OPTIONAL) + ["bogus", "X_px", ""]
    header = draw(st.lists(st.sampled_from(names), min_size=1, max_size=8))
    if draw(st.booleans()):  # mostly well-formed headers, to get past the header checks
        header = list(REQUIRED) + draw(st.lists(st.sampled_from(OPTIONAL), unique=True))
    n_rows = draw(st.integers(0, 8))
    rows = []
    for _ in range(n_rows):
        k = len(header) + draw(st.sampled_from([0, 0, 0, -1, 1]))
        rows.append(",".join(draw(st.lists(_cell, min_size=max(k, 0), max_size=max(k, 0)))))
    comments = draw(st.lists(st.just("# c"), max_size=2))
    return "\n".join(comments + [",".join(header)] + rows)


@SETTINGS
@given(_csv())
def test_lab_csv_structured(text):
    _check_csv(text)


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 3), st.sampled_from([0.0, 1.0, 2.0]),
                          st.floats(-1e6, 1e6), st.floats(-1e6, 1e6),
                          st.sampled_from([None, 0.0, 0.1, 1e200])), min_size=1, max_size=12))
def test_frame_level_rows(rows):
    # Frame-level files: positions, repeated or not, at equal or different angles, with or
    # without a sigma_px column (including σ = 0 and σ² overflowing).
    with_sigma = rows[0][4] is not None
    lines = ["position,theta1_deg,theta2_deg,x_px,y_px" + (",sigma_px" if with_sigma else "")]
    for p, t, x, y, s in rows:
        cells = [str(p), repr(t), repr(t / 2), repr(x), repr(y)]
        if with_sigma:
            cells.append(repr(s if s is not None else 0.1))
        lines.append(",".join(cells))
    _check_csv("\n".join(lines))


@SETTINGS
@given(st.one_of(st.text(), _csv()))
def test_apply_tables(text):
    # The reader of starcal apply's pixel files: extra columns allowed.
    from starcal.io.labcsv import parse_table

    try:
        header, values, lines, cells = parse_table(text, "p.csv", ("x_px", "y_px"),
                                                   other_columns=True)
    except InputError as e:
        assert str(e).startswith("p.csv") and "\n" not in str(e)
        return
    assert len(cells) == len(lines) == len(values["x_px"]) >= 1
    assert all(len(c) == len(header) for c in cells)


def _check_toml(text: str) -> None:
    try:
        d = parse_sensor_toml(text, "h.toml")
    except InputError as e:
        msg = str(e)
        assert msg.startswith("h.toml") and "\n" not in msg, msg
        return
    assert isinstance(d, SensorDescription)
    p = d.parameters
    assert ((p.lower <= p.values) & (p.values <= p.upper)).all() and p.n_free >= 1


@SETTINGS
@given(st.text())
def test_sensor_toml_arbitrary_text(text):
    _check_toml(text)


_toml_value = st.recursive(
    st.one_of(st.integers(-10**30, 10**30).map(str), st.integers(0, 2000).map(str),
              st.floats(allow_nan=True, allow_infinity=True).map(
                  lambda v: "nan" if v != v else ("inf" if v == float("inf") else
                                                  ("-inf" if v == float("-inf") else repr(v)))),
              st.sampled_from(["true", "false", '"text"', "0.0055", "35.0", "1" + "0" * 400,
                               "1979-05-27", "[1024, 1024]", "[0.0055, 0.0055]", "[30.0, 40.0]",
                               '["f", "u0"]', '["f", "f"]', "[]", "{a = 1}", "-0.5"])),
    lambda inner: st.lists(inner, max_size=3).map(lambda v: "[" + ", ".join(v) + "]"),
    max_leaves=6)


@st.composite
def _toml(draw):
    from starcal.model.parameters import PARAMETER_NAMES

    keys = {"sensor": ["name", "pixel_size_mm", "resolution_px", "focal_length_mm", "pixel"],
            "parameters": ["free", "frees"],
            "parameters.values": list(PARAMETER_NAMES) + ["zz"],
            "parameters.bounds": list(PARAMETER_NAMES) + ["zz"]}
    out = []
    tables = draw(st.lists(st.sampled_from(list(keys) + ["other"]), unique=True, max_size=5))
    if draw(st.booleans()):  # a plausible sensor table, so that the later checks are reached
        out += ["[sensor]", "pixel_size_mm = 0.0055", "resolution_px = [1024, 1024]",
                "focal_length_mm = 35.0"]
        tables = [t for t in tables if t != "sensor"]
    for t in tables:
        out.append(f"[{t}]")
        for k in draw(st.lists(st.sampled_from(keys.get(t, ["x"])), unique=True, max_size=4)):
            out.append(f"{k} = {draw(_toml_value)}")
    return "\n".join(out) + "\n"


@SETTINGS
@given(_toml())
def test_sensor_toml_structured(text):
    _check_toml(text)
