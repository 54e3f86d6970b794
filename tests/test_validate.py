"""prtbake.validate: the shared argument and flag validators."""

import numpy as np
import pytest

from prtbake.validate import check_bands, check_finite, check_flag, check_int, float_array, int_list, positive_float_list


def test_check_int_takes_python_and_numpy_integers_only():
    assert check_int(np.int32(4), "n") == 4 and type(check_int(np.int32(4), "n")) is int
    for bad in (True, np.bool_(True), 2.0, "2"):
        with pytest.raises(TypeError, match="n must be an integer"):
            check_int(bad, "n")
    with pytest.raises(ValueError, match=r"^n must be >= 0, got -1$"):
        check_int(-1, "n", at_least=0)


def test_check_bands_names_the_argument():
    assert check_bands(1) == 1
    with pytest.raises(ValueError, match=r"^n_out must be >= 1, got 0$"):
        check_bands(0, "n_out")


def test_float_array_promotes_ints_and_float16_and_refuses_the_rest():
    assert float_array([1, 2], "x").dtype == np.float64
    assert float_array(np.ones(2, np.float16), "x").dtype == np.float32
    a = np.ones(3, np.float32)
    assert float_array(a, "x") is a  # no copy for the accepted dtypes
    with pytest.raises(TypeError, match="x must be a float32 or float64 array, got dtype complex128"):
        float_array(np.ones(2, complex), "x")


def test_check_finite():
    check_finite(np.zeros(3), "x")
    for v in (np.nan, np.inf, -np.inf):
        with pytest.raises(ValueError, match="^x contains NaN or Inf$"):
            check_finite(np.array([0.0, v]), "x")


def test_flag_checks_keep_their_messages():
    assert check_flag(8, "--height", 8) == 8
    with pytest.raises(ValueError, match=r"^--height must be >= 8, got 7$"):
        check_flag(7, "--height", 8)
    assert int_list(" 1,2 ,", "--counts") == [1, 2]
    with pytest.raises(ValueError, match="must be comma-separated integers"):
        int_list("1,x", "--counts")
    with pytest.raises(ValueError, match="must list integers >= 1"):
        int_list("", "--counts")
    assert positive_float_list("0.5", "--tols") == [0.5]
    with pytest.raises(ValueError, match="must list positive numbers"):
        positive_float_list("0.5,0", "--tols")
