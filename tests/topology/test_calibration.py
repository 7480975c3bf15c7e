"""Temperature scaling and expected calibration error of the over/under classifier's scores."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo.topology.calibration import calibrated, expected_calibration_error, fit_temperature, sigmoid


def data(n: int = 5000, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    truth = rng.normal(0, 2, n)
    return truth, (rng.random(n) < sigmoid(truth)).astype(int)


@pytest.mark.parametrize("factor", [0.5, 1.0, 2.5])
def test_temperature_undoes_over_and_under_confidence(factor):
    truth, y = data()
    t = fit_temperature(factor * truth, y)
    assert t == pytest.approx(factor, rel=0.1)


def test_calibration_lowers_the_ece():
    truth, y = data()
    raw = sigmoid(4 * truth)
    t = fit_temperature(4 * truth, y)
    assert expected_calibration_error(calibrated(4 * truth, t), y) < 0.5 * expected_calibration_error(raw, y)
    assert expected_calibration_error(calibrated(4 * truth, t), y) < 0.03


def test_ece_of_perfect_and_worst_predictions():
    y = np.array([1, 0, 1, 0])
    assert expected_calibration_error(np.array([1.0, 0.0, 1.0, 0.0]), y) == 0.0
    assert expected_calibration_error(np.array([0.0, 1.0, 0.0, 1.0]), y) == 1.0


def test_sigmoid_is_stable():
    assert sigmoid(np.array([-1000.0, 0.0, 1000.0])) == pytest.approx([0.0, 0.5, 1.0])


def test_bad_input():
    with pytest.raises(ValueError, match="labels must be 0"):
        fit_temperature(np.zeros(3), np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="as many labels"):
        fit_temperature(np.zeros(3), np.array([0, 1]))
    with pytest.raises(ValueError, match="positive"):
        calibrated(np.zeros(2), 0.0)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        expected_calibration_error(np.array([1.5]), np.array([1]))
