import numpy as np
import pytest

from cocoa_db.errors import InvalidInput
from cocoa_db.validate import check_int


def test_check_int_accepts_whole_numbers_in_range():
    assert check_int("n", 3, low=1) == 3
    assert check_int("n", np.int64(4), low=0, high=4) == 4
    assert type(check_int("n", np.int32(2))) is int


@pytest.mark.parametrize("value, shown", [(True, "True"), (2.0, "2.0"), ("3", "'3'"), (0, "0"), (5, "5")])
def test_check_int_names_the_argument_and_the_allowed_range(value, shown):
    with pytest.raises(InvalidInput, match=rf"^workers must be an integer in \[1, 4\], got {shown}$"):
        check_int("workers", value, low=1, high=4)
