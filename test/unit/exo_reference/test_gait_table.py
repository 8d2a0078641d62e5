"""Precomputed references of B runs: each row is its gait's sample at that run's time, in the
pattern of times the closed loop samples (t(k), and t(max(k − d, 0)) + L)."""
import numpy as np
import pytest

from exo_afoftsmc.base.errors import ParameterError
from exo_reference.gait import GaitConfig, GaitReference
from exo_reference.gait_table import GaitTable, LoopReference

GAITS = [GaitReference(GaitConfig()),
         GaitReference(GaitConfig(cadence_scale=1.15, rom_scale=0.9, phase=0.3)),
         GaitReference(GaitConfig(ramp_time=0.8, phase=0.55)),
         GaitReference(GaitConfig(step_height_scale=1.2, cadence_scale=0.85, ramp_time=0.3))]
FIELDS = ("q", "dq", "ddq", "q_next", "dq_next")


def assert_sample(batch, b, expected):
    assert batch.t[b] == expected.t
    for name in FIELDS:
        np.testing.assert_allclose(getattr(batch, name)[b], getattr(expected, name),
                                   rtol=0.0, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(batch.x_d[b], expected.x_d, rtol=0.0, atol=1e-12)


def test_table_rows_are_the_gaits_samples_at_per_run_times():
    rng = np.random.default_rng(2)
    times = np.sort(rng.uniform(-0.2, 4.0, (len(GAITS), 300)), axis=1)
    times[:, :3] = [0.0, 0.1, 0.25]                       # inside the ramps
    table = GaitTable(GAITS, times)
    assert len(table) == 300
    for k in range(0, 300, 7):
        row = table.row(k)
        assert row.q.shape == (len(GAITS), 2) and row.t.shape == (len(GAITS),)
        for b, gait in enumerate(GAITS):
            assert_sample(row, b, gait.sample(times[b, k]))
    index = np.array([5, 0, 299, 17])
    taken = table.take(index)
    for b, gait in enumerate(GAITS):
        assert_sample(taken, b, gait.sample(times[b, index[b]]))
    with pytest.raises(ValueError):
        table.row(3).q[0, 0] = 1.0                        # samples are read-only


@pytest.mark.parametrize("lead,delays", [(0.0, [0, 0, 0, 0]), (0.0, [0, 1, 2, 1]),
                                         (0.002, [0, 0, 0, 0]), (0.003, [1, 0, 3, 1])])
def test_loop_reference_gives_what_the_closed_loop_samples(lead, delays):
    """The scalar loop (closed_loop.run): ref = gait.sample(t[k]) and, with a lead time or a
    sensor delay, ahead = gait.sample(t[max(k − d, 0)] + lead), t = arange(N) · dt."""
    steps = 1500
    dts = np.array([0.001, 0.001, 0.0005, 0.002])
    loop = LoopReference(GAITS, steps, dts, np.array(delays), lead)
    for k in list(range(6)) + list(range(6, steps, 97)):
        ref, ahead = loop.at(k)
        for b, gait in enumerate(GAITS):
            t = np.arange(steps) * dts[b]
            assert_sample(ref, b, gait.sample(t[k]))
            assert_sample(ahead, b, gait.sample(t[max(k - delays[b], 0)] + lead))
        if not (lead or any(delays)):
            assert ahead is ref


def test_a_runs_table_does_not_depend_on_its_companions():
    steps = 800
    alone = LoopReference(GAITS[2:3], steps, 0.001, np.array([1]), 0.002)
    mixed = LoopReference(GAITS[::-1] + GAITS[2:3], steps, 0.001, np.array([0, 3, 2, 0, 1]),
                          0.002)
    for k in (0, 1, 2, 400, 799):
        for a, b in zip(alone.at(k), mixed.at(k)):
            for name in FIELDS:
                assert np.array_equal(getattr(a, name)[0], getattr(b, name)[4])


def test_bad_tables_are_refused_by_name():
    with pytest.raises(ParameterError, match="times"):
        GaitTable(GAITS, np.zeros((3, 10)))
    with pytest.raises(ParameterError, match="gaits"):
        GaitTable([], np.zeros(10))
    with pytest.raises(ParameterError, match="delays"):
        LoopReference(GAITS, 10, 0.001, np.array([0, 1, -1, 0]))
    with pytest.raises(ParameterError, match="delays"):
        LoopReference(GAITS, 10, 0.001, np.array([0.5, 1, 1, 0]))
