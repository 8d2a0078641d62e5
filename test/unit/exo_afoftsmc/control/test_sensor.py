"""The measurement model between plant and law (exo_afoftsmc.control.sensor): delay, noise,
quantisation, and the values it refuses."""
import math

import numpy as np
import pytest

from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.control.sensor import Sensor, SensorConfig, encoder_resolution


def test_delay_shifts_a_sequence_by_exactly_d_steps():
    xs = np.arange(40.0).reshape(10, 4)
    for d in (1, 3):
        s = Sensor(SensorConfig(delay=d))
        out = np.array([s.step(x) for x in xs])
        np.testing.assert_array_equal(out[d:], xs[:-d])
        np.testing.assert_array_equal(out[:d], np.repeat(xs[:1], d, axis=0))


def test_noise_and_quantisation():
    r = encoder_resolution(14)
    assert r == pytest.approx(2 * math.pi / 16384)
    x = np.array([0.123456, -0.654321, 1.5, -2.5])
    y = Sensor(SensorConfig(resolution=r)).step(x)
    np.testing.assert_allclose(y[:2] / r, np.round(y[:2] / r), atol=1e-9)
    assert np.all(np.abs(y[:2] - x[:2]) <= r / 2 + 1e-15)
    np.testing.assert_array_equal(y[2:], x[2:])             # velocities are not quantised
    noisy = Sensor(SensorConfig(position_noise=1e-3, velocity_noise=0.1), seed=5)
    samples = np.array([noisy.step(np.zeros(4)) for _ in range(4000)])
    np.testing.assert_allclose(samples.std(axis=0), [1e-3, 1e-3, 0.1, 0.1], rtol=0.06)
    again = Sensor(SensorConfig(position_noise=1e-3, velocity_noise=0.1), seed=5)
    np.testing.assert_array_equal(again.step(np.zeros(4)), samples[0])   # same seed, same stream


@pytest.mark.parametrize("kwargs", [{"position_noise": -1.0}, {"resolution": math.nan},
                                    {"delay": -1}, {"delay": 0.5}, {"delay": True}])
def test_sensor_config_refuses_bad_values(kwargs):
    with pytest.raises(ParameterError):
        SensorConfig(**kwargs)
