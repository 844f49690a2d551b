"""Depth hypotheses: values, order and argument checks."""

import numpy as np
import pytest

from aarmvs.errors import AarmvsError
from aarmvs.geometry.hypotheses import inverse_depth_hypotheses, linear_hypotheses, linear_hypotheses_between


def test_linear_hypotheses_follow_the_cam_file_convention():
    values = linear_hypotheses(425.0, 2.5 * 3.0, 64)
    assert values.shape == (64,)
    assert values[0] == 425.0 and values[1] == 432.5
    assert values[-1] == pytest.approx(425.0 + 63 * 7.5)


def test_linear_between_includes_both_ends():
    values = linear_hypotheses_between(1.0, 3.0, 5)
    np.testing.assert_allclose(values, [1.0, 1.5, 2.0, 2.5, 3.0])


def test_inverse_hypotheses_are_even_in_inverse_depth_and_ascending():
    values = inverse_depth_hypotheses(2.0, 50.0, 33)
    assert values[0] == 2.0 and values[-1] == 50.0
    assert np.all(np.diff(values) > 0)
    np.testing.assert_allclose(np.diff(1.0 / values), np.full(32, (1 / 50 - 1 / 2) / 32), rtol=1e-9)


def test_single_hypothesis_is_depth_min():
    assert linear_hypotheses_between(2.0, 3.0, 1).tolist() == [2.0]
    assert inverse_depth_hypotheses(2.0, 3.0, 1).tolist() == [2.0]


@pytest.mark.parametrize(
    "call",
    [
        lambda: linear_hypotheses(1.0, 0.0, 4),
        lambda: linear_hypotheses(-1.0, 1.0, 4),
        lambda: linear_hypotheses(1.0, 1.0, 0),
        lambda: linear_hypotheses_between(3.0, 2.0, 4),
        lambda: inverse_depth_hypotheses(0.0, 2.0, 4),
        lambda: inverse_depth_hypotheses(1.0, float("inf"), 4),
        lambda: linear_hypotheses_between(1.0, 2.0, 2.5),
    ],
)
def test_bad_arguments_raise_user_errors(call):
    with pytest.raises(AarmvsError):
        call()
