"""The calibration JSON written in one walk (issue 20, item 2): the text of
``json.dumps(jsonable(v), indent=2, allow_nan=False)``, character for character."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from starcal.io.calibration_json import dumps, encode_indented, jsonable, to_dict


def _json(v) -> str:
    return json.dumps(jsonable(v), indent=2, allow_nan=False)


def _same(v) -> None:
    # The same text, or the same refusal (json refuses an inf inside a tuple, which jsonable
    # leaves alone).
    try:
        want = _json(v)
    except (TypeError, ValueError) as e:
        with pytest.raises(type(e)) as got:
            encode_indented(v)
        assert str(got.value) == str(e)
    else:
        assert encode_indented(v) == want


_scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70),
                     st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
                     st.floats(width=32).map(np.float32), st.integers(-5, 5).map(np.int64),
                     st.booleans().map(np.bool_))
_trees = st.recursive(_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=4), inner, max_size=4),
    st.lists(inner, max_size=3).map(tuple)), max_leaves=25)


@settings(max_examples=300, deadline=None)
@given(_trees)
def test_any_tree_is_written_as_json_writes_it(tree):
    _same(tree)


@pytest.mark.parametrize("value", [
    np.arange(6.0).reshape(2, 3), np.array([1.0, np.nan, np.inf]), np.arange(4),
    np.array([True, False]), np.zeros((0, 3)), np.array([1 + 2j], dtype=object),
    {"a": np.float64(0.1), "b": [np.array([[1.5, -np.inf]]), {"c": None}], "é": "ü\n\""},
    {1: 2}, {"k": (1.0, 2)}, [], {}, [[], {}], 0.1 + 0.2, -0.0, 1e300, 5e-324,
])
def test_arrays_numpy_scalars_and_odd_keys_as_json(value):
    _same(value)


def test_what_json_refuses_is_refused_alike():
    with pytest.raises(TypeError):
        _json({"a": object()})
    _same({"a": object()})


def test_a_sky_calibration_file_is_the_text_json_wrote():
    from starcal.sky.simulate import simulate_sky
    from starcal.workflows.sky import calibrate_sky

    sim = simulate_sky(30, 15, 0.1, seed=3)
    cal = calibrate_sky(sim.matches, (1024, 768), terms="q1", seed=1, loss="cauchy").calibration
    assert math.isfinite(cal.parameters["f"])
    assert dumps(cal) == json.dumps(to_dict(cal), indent=2, allow_nan=False) + "\n"
