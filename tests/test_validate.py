from dataclasses import dataclass

import numpy as np
import pytest

from cocoa_db.errors import InvalidInput
from cocoa_db.validate import check_fields, check_int, check_number


def test_check_int_accepts_whole_numbers_in_range():
    assert check_int("n", 3, low=1) == 3
    assert check_int("n", np.int64(4), low=0, high=4) == 4
    assert type(check_int("n", np.int32(2))) is int


@pytest.mark.parametrize("value, shown", [(True, "True"), (2.0, "2.0"), ("3", "'3'"), (0, "0"), (5, "5")])
def test_check_int_names_the_argument_and_the_allowed_range(value, shown):
    with pytest.raises(InvalidInput, match=rf"^workers must be an integer in \[1, 4\], got {shown}$"):
        check_int("workers", value, low=1, high=4)


def test_check_number_accepts_finite_reals_and_returns_floats():
    assert check_number("x", 2) == 2.0 and type(check_number("x", np.float32(0.5))) is float
    assert check_number("x", 0, nonnegative=True) == 0.0
    assert check_number("x", -1.5) == -1.5
    with pytest.raises(InvalidInput, match=r"^m1 must be a finite number > 0 kg, got -1$"):
        check_number("m1", -1, positive=True, unit="kg")


@pytest.mark.parametrize("value, options, bound", [
    (True, {}, ""), ("1", {}, ""), (float("nan"), {}, ""), (float("inf"), {"positive": True}, " > 0"),
    (0.0, {"positive": True}, " > 0"), (-1e-9, {"nonnegative": True}, " >= 0"), (None, {"nonnegative": True}, " >= 0"),
])
def test_check_number_names_the_argument_the_value_and_the_bound(value, options, bound):
    with pytest.raises(InvalidInput, match=rf"^mass must be a finite number{bound}, got "):
        check_number("mass", value, **options)


def test_check_fields_names_the_config_type_and_field():
    @dataclass(frozen=True)
    class Cfg:
        a: float = 1.0
        n: int = 0

    check_fields(Cfg(), ("a",), check_number, positive=True)
    with pytest.raises(InvalidInput, match=r"^Cfg\.n must be an integer >= 1, got 0$"):
        check_fields(Cfg(), ("n",), check_int, low=1)


def test_check_transforms_accepts_rigid_and_names_the_first_bad_entry():
    from scipy.spatial.transform import Rotation

    from cocoa_db.validate import check_transforms

    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, :3] = Rotation.random(5, random_state=3).as_matrix()
    T[:, :3, 3] = np.arange(15.0).reshape(5, 3)
    assert check_transforms("T_world_tool", T) is not None
    mirrored = T.copy()
    mirrored[3, :3, 0] *= -1.0                        # orthonormal, det -1
    with pytest.raises(InvalidInput, match=r"T_world_tool .*entry \[3\]"):
        check_transforms("T_world_tool", mirrored)
    sheared = T.copy()
    sheared[2, 0, 1] += 1e-3
    with pytest.raises(InvalidInput, match=r"entry \[2\]"):
        check_transforms("T_world_tool", sheared)
    bottom = T.copy()
    bottom[4, 3, 2] = 1e-3
    with pytest.raises(InvalidInput, match=r"entry \[4\]"):
        check_transforms("T_world_tool", bottom)
