"""The measurement model between plant and law (exo_afoftsmc.control.sensor): delay, noise,
quantisation, and the values it refuses."""
import math

import numpy as np
import pytest

from exo_afoftsmc.base.errors import ParameterError
from exo_afoftsmc.control.sensor import BatchSensor, Sensor, SensorConfig, encoder_resolution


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


BATCH_CONFIGS = [SensorConfig(), SensorConfig(position_noise=1e-3, velocity_noise=0.05),
                 SensorConfig(velocity_noise=0.2, delay=1), SensorConfig(position_noise=2e-3),
                 SensorConfig(resolution=encoder_resolution(12), delay=3),
                 SensorConfig(position_noise=5e-4, velocity_noise=0.01,
                              resolution=encoder_resolution(14), delay=2),
                 SensorConfig(delay=1)]


def test_batch_sensor_is_each_runs_sensor_bit_for_bit():
    """Noise streams (drawn a block ahead, across block boundaries), quantisation and each
    run's delay with the scalar's start-up (its first reading repeated)."""
    seeds = [11, 12, 13, np.random.SeedSequence(4), 15, 16, 17]
    rng = np.random.default_rng(0)
    xs = rng.uniform(-2.0, 2.0, (1100, len(BATCH_CONFIGS), 4))
    scalars = [Sensor(c, s) for c, s in zip(BATCH_CONFIGS, seeds)]
    batch = BatchSensor(BATCH_CONFIGS, seeds, block=256)
    for k, x in enumerate(xs):
        y = batch.step(x)
        expected = np.array([s.step(row) for s, row in zip(scalars, x)])
        assert np.array_equal(y, expected), k
    batch.reset()
    restarted = [Sensor(c, s) for c, s in zip(BATCH_CONFIGS, seeds)]
    for x in xs[:300]:
        assert np.array_equal(batch.step(x), [s.step(row) for s, row in zip(restarted, x)])


def test_batch_sensor_noise_is_a_runs_own_stream():
    """A run's readings do not depend on its companions (their noise, delay or number)."""
    xs = np.random.default_rng(1).uniform(-1.0, 1.0, (600, 4))
    alone = BatchSensor(BATCH_CONFIGS[5:6], [16])
    ys = [alone.step(x[None])[0] for x in xs]
    mixed = BatchSensor(BATCH_CONFIGS[:6] + BATCH_CONFIGS[5:], [1, 2, 3, 4, 5, 16, 7, 8])
    for x, y in zip(xs, ys):
        assert np.array_equal(mixed.step(np.repeat(x[None], 8, axis=0))[5], y)


def test_batch_sensor_refuses_bad_shapes():
    with pytest.raises(ParameterError, match="seeds"):
        BatchSensor(BATCH_CONFIGS, [1, 2])
    with pytest.raises(ParameterError, match="x"):
        BatchSensor(BATCH_CONFIGS).step(np.zeros(4))
    with pytest.raises(ParameterError, match="configs"):
        BatchSensor([])
