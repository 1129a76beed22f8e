"""Validators at the API edge say where, what was expected and what was found."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.errors import ConfigError, FormatError
from drivers.validate import (
    Where,
    choice,
    integer,
    matrix,
    number,
    require,
    rotation,
    sequence,
    string,
    vector,
)

AT = Where("f.json")


@pytest.mark.parametrize(("call", "message"), [
    (lambda: number("3", AT / "x"), "f.json: x: expected a number, got '3'"),
    (lambda: number(True, AT / "x"), "f.json: x: expected a number, got true"),
    (lambda: number(-1, AT / "x", positive=True), "expected a positive number, got -1"),
    (lambda: number(5, AT / "x", max=4), "expected a number <= 4, got 5"),
    (lambda: number(float("inf"), AT / "x"), "expected a finite number"),
    (lambda: integer(1.5, AT / "n"), "f.json: n: expected an integer, got 1.5"),
    (lambda: vector([1, 2], AT / "t", 3),
     "f.json: t: expected a list of 3 numbers, got a list of length 2"),
    (lambda: vector([1, "a", 3], AT / "t", 3), "expected a list of 3 numbers"),
    (lambda: matrix([[1, 0], [0, 1]], AT / "K", (3, 3)),
     "f.json: K: expected a 3x3 matrix, got a 2x2 matrix"),
    (lambda: matrix({"a": 1}, AT / "K", (3, 3)), "expected a 3x3 matrix, got an object"),
    (lambda: require({}, "K", AT / "cameras" / "cam0"),
     "f.json: cameras.cam0.K: missing required field"),
    (lambda: choice("x", AT / "scale", ("metric", "relative")),
     "expected one of 'metric', 'relative', got 'x'"),
    (lambda: string("", AT / "name"), "expected a non-empty string, got ''"),
    (lambda: sequence(3, AT / "obstacles"), "expected a list, got 3"),
    (lambda: rotation(np.diag([1, 1, -1]), AT / "R"), "det +1"),
    (lambda: rotation(np.eye(3) * 1.1, AT / "R"), "rotation matrix"),
])
def test_messages(call, message):
    with pytest.raises(FormatError) as e:
        call()
    assert message in str(e.value)


def test_list_index_paths():
    at = Where("f.json") / "obstacles" / 2 / "min"
    assert at.field == "obstacles[2].min"


def test_values_converted():
    assert matrix([[1, 2, 3]] * 3, AT, (3, 3)).dtype == float
    assert vector([1, 2, 3], AT, 3).shape == (3,)
    assert number(np.float32(2.5), AT) == 2.5
    R = rotation([[0, -1, 0], [1, 0, 0], [0, 0, 1]], AT)
    assert R.shape == (3, 3)


def test_config_flavour_locates_line():
    at = Where("rig.toml", locate=lambda f: 7 if f == "heads.h.pan_id" else None, config=True)
    with pytest.raises(ConfigError) as e:
        integer("x", at / "heads" / "h" / "pan_id")
    assert str(e.value).startswith("rig.toml:7: heads.h.pan_id: expected an integer")
