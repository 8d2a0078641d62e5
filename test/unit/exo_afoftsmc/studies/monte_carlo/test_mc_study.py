"""Monte-Carlo draws: a pure function of (seed, index), over the documented ranges, with the
fixed (-p) values applied over them."""
import numpy as np

from exo_afoftsmc.studies.monte_carlo.study import MOT_TRIAL, Study, draw_parameters
from mc_helpers import SHORT


def test_draws_depend_only_on_seed_and_index():
    a = draw_parameters(3, 5)
    assert draw_parameters(3, 5) == a
    assert draw_parameters(3, 6) != a and draw_parameters(4, 5) != a
    p = a["plant"]
    assert all(0.8 <= p[k] <= 1.2 for k in ("mass_scale", "inertia_scale", "com_scale"))
    assert 1.0 <= p["disturbance_omega"] <= 1000.0 and p["disturbance"] == "sin_t"
    assert all(abs(o) <= 0.05 for o in p["initial_offset"])
    r = a["reference"]
    assert 0.7 <= r["gait.cadence_scale"] <= 1.3 and 0.5 <= r["gait.rom_scale"] <= 1.0
    assert a["sensor"]["delay"] in (0, 1) and 13 <= a["sensor"]["encoder_bits"] <= 17


def test_draws_cover_the_ranges_and_both_gait_sources():
    draws = [draw_parameters(11, i) for i in range(200)]
    sources = {d["reference"]["gait.source"] for d in draws}
    assert sources == {"builtin", str(MOT_TRIAL)}
    delays = [d["sensor"]["delay"] for d in draws]
    assert 60 < sum(delays) < 140
    omegas = np.log10([d["plant"]["disturbance_omega"] for d in draws])
    assert omegas.min() < 0.3 and omegas.max() > 2.7


def test_fixed_values_apply_over_the_draw():
    st = Study(seed=1, n=2, duration=SHORT,
               fixed={"sensor": {"delay": 0}, "plant": {"mass_scale": 1.0}})
    for i in range(2):
        d = st.draw(i)
        assert d["sensor"]["delay"] == 0 and d["plant"]["mass_scale"] == 1.0
