"""The spacecraft suite: every sigma, bias and quantization the config states reaches the signals (sample statistics
over many runs against the configured values), the suite's defaults are the documented datasheet values, and each
can be overridden."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from controllers.feedback import SPACECRAFT, spacecraft_sensors, suite
from framework.sensing import Accelerometer, Encoders, Gyro, RelativeNavigation, StarTracker

RUNS = 1500  # runs side by side, each its own generator: a standard deviation is known to about 2 % (1.8 %)


@pytest.fixture(scope="module")
def moving(paper_loaded):
    """One state and rate of the paper robot, turned and moving (every signal non-zero)."""
    rng = np.random.default_rng(4)
    x = paper_loaded.zero_momentum_state(rng.uniform(-1, 1, 6), rng.normal(size=6), quat_B=Rotation.random(
        random_state=3).as_quat())
    xdot = paper_loaded.forward_dynamics(x, rng.normal(size=6) * 10)
    return paper_loaded, np.tile(x, (RUNS, 1)), np.tile(xdot, (RUNS, 1))


def rngs(seed: int = 0) -> list:
    return [np.random.default_rng([seed, k]) for k in range(RUNS)]


def test_the_suite_is_the_datasheet_values_and_each_is_overridden(paper_loaded):
    parts = {p.name: p for p in spacecraft_sensors()}
    assert set(parts) == set(SPACECRAFT)
    assert parts["star_tracker"].options["cross_sigma"] == pytest.approx(math.radians(2 / 3600))  # 2 arcsec
    assert parts["gyro"].options["noise_density"] == pytest.approx(math.radians(0.07) / 60)  # 0.07 deg/sqrt(h)
    assert parts["encoders"].options["step"] == pytest.approx(2 * math.pi / 2**20)  # 20 bits per turn
    changed = {p.name: p for p in spacecraft_sensors({"gyro": {"noise_density": 1e-3}}, scale=0.5)}
    assert changed["gyro"].options["noise_density"] == 0.5e-3  # overridden, then scaled
    assert changed["encoders"].options["step"] == parts["encoders"].options["step"]  # a resolution is not scaled
    with pytest.raises(ValueError, match="no sensor 'radar'"):
        spacecraft_sensors({"radar": {}})
    with pytest.raises(ValueError, match="kinematic Kalman"):
        suite("spacecraft", estimator="kalman")


def test_the_star_tracker_noise_is_its_sigmas_in_the_base_frame(moving):
    model, X, Xdot = moving
    sensor = StarTracker(model, {"cross_sigma": 1e-4, "roll_sigma": 5e-4})
    seen = sensor.measure(0.0, X, Xdot, rngs())["quat_B"]
    error = (Rotation.from_quat(X[:, 3:7]).inv() * Rotation.from_quat(seen)).as_rotvec()  # in the base frame
    assert np.std(error, axis=0) == pytest.approx([1e-4, 1e-4, 5e-4], rel=0.07)
    assert np.array_equal(sensor.variances()["quat_B"], [1e-8, 1e-8, 2.5e-7])


@pytest.mark.parametrize("cls, signal", [(Gyro, "w_B"), (Accelerometer, "a_B")])
def test_a_rate_sensor_has_its_white_noise_and_its_walking_bias(moving, cls, signal):
    model, X, Xdot = moving
    options = {"noise_density": 2e-4, "bias_sigma": 3e-3, "bias_walk": 1e-3, "rate_hz": 100.0}
    sensor = cls(model, options)
    exact = cls(model, options).measure(0.0, X, Xdot, None)[signal]
    first = sensor.measure(0.0, X, Xdot, rngs()) [signal] - exact
    bias0 = sensor.bias.copy()
    assert np.std(bias0, axis=0) == pytest.approx(np.full(3, 3e-3), rel=0.07)  # the bias at the start
    white = first - bias0
    assert np.std(white, axis=0) == pytest.approx(np.full(3, 2e-4 * 10), rel=0.07)  # density x sqrt(rate)
    sensor.measure(4.0, X, Xdot, None)
    sensor.measure(4.0, X, Xdot, rngs(1))
    assert np.std(sensor.bias - bias0, axis=0) == pytest.approx(np.full(3, 1e-3 * 2), rel=0.07)  # walk sqrt(4 s)
    assert sensor.variances() == {signal: pytest.approx(4e-6)} and sensor.biases() == {signal: (3e-3, 1e-3)}


def test_the_encoders_are_quantized_and_the_rates_noisy(moving):
    model, X, Xdot = moving
    sensor = Encoders(model, {"step": 1e-3, "rate_sigma": 2e-3})
    seen = sensor.measure(0.0, X + np.random.default_rng(2).uniform(-0.5, 0.5, (RUNS, 1)) * 1e-3, Xdot, rngs())
    assert np.allclose(seen["q"] / 1e-3, np.round(seen["q"] / 1e-3), atol=1e-9)  # on the grid
    assert np.std(seen["qd"] - X[:, 19:25], axis=0) == pytest.approx(np.full(6, 2e-3), rel=0.07)
    assert sensor.variances() == {"q": pytest.approx(1e-6 / 12), "qd": pytest.approx(4e-6)}


def test_the_relative_navigation_sees_the_base_position_and_velocity(moving):
    model, X, Xdot = moving
    sensor = RelativeNavigation(model, {"sigma": 0.01, "velocity_sigma": 1e-3})
    seen = sensor.measure(0.0, X, Xdot, rngs())
    assert np.std(seen["r_B"] - X[:, 0:3], axis=0) == pytest.approx(np.full(3, 0.01), rel=0.07)
    v_base = Rotation.from_quat(X[:, 3:7]).inv().apply(X[:, 13:16])
    assert np.std(seen["v_B"] - v_base, axis=0) == pytest.approx(np.full(3, 1e-3), rel=0.07)
