"""analysis.figures: the PNG figures of synthetic runs, their envelopes and mode marks, and
figures on their own Agg canvas."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from exo_afoftsmc.analysis import figures
from exo_afoftsmc.analysis.figures import FIGURE_FILES, write_figures
from exo_afoftsmc.analysis.report import write_report
from exo_afoftsmc.analysis.run import run_metrics
from synthetic_runs import DT, png_size, run_python
from synthetic_sessions import SESSION, SPANS, WARN


def test_figures_are_non_empty_pngs(tmp_path, two_runs):
    files = write_figures(two_runs, tmp_path / "figs")
    names = {p.name for p in files}
    assert names == set(FIGURE_FILES.values())
    for path in files:
        width, height = png_size(path)
        assert width > 300 and height > 300
        assert path.stat().st_size > 10_000
    paths = write_report(two_runs, [run_metrics(r) for r in two_runs], tmp_path / "figs",
                         "x", figures=files)
    text = paths["report"].read_text()
    for name in names:
        assert f"]({name})" in text


def test_no_gain_figure_without_afoftsmc(tmp_path, two_runs):
    files = write_figures(two_runs[1:], tmp_path)
    assert FIGURE_FILES["adaptive_gain"] not in {p.name for p in files}
    assert FIGURE_FILES["sliding"] in {p.name for p in files}


def test_envelope_keeps_extremes():
    t = np.arange(100_000) * 1e-3
    y = np.sin(t) + (np.arange(t.size) == 54_321) * 5.0
    tp, yp = figures._envelope(t, y, buckets=500)
    assert tp.size <= 2 * 500 + 200
    assert yp.max() == y.max() and yp.min() == y.min()
    assert np.all(np.diff(tp) >= 0)


def test_figures_mark_every_transition(tmp_path, session_run):
    files = write_figures([session_run], tmp_path / "modes")
    assert {p.name for p in files} == set(FIGURE_FILES.values())
    for path in files:
        width, height = png_size(path)
        assert width > 300 and height > 300 and path.stat().st_size > 10_000
    marks = figures._mode_marks([session_run])
    assert marks.lines == tuple((pytest.approx(s[0] * 1e-9, abs=1e-6), s[4] == WARN)
                                for s in SESSION)
    assert [mode for _, mode in marks.labels] == [s[1] for s in SESSION]
    shaded = sorted((a, b, mode) for mode, ss in SPANS.items()
                    if mode not in ("walking", "unknown") for a, b in ss)
    assert sorted(marks.spans) == [(pytest.approx(a * DT, abs=1e-6),
                                    pytest.approx(b * DT, abs=1e-6), mode)
                                   for a, b, mode in shaded]
    bare = write_figures([dataclasses.replace(session_run, modes=())], tmp_path / "bare")
    for marked, plain in zip(files, bare):
        assert marked.name == plain.name
        assert marked.read_bytes() != plain.read_bytes()
    assert figures._mode_marks([dataclasses.replace(session_run, modes=())]) == \
        figures._ModeMarks()


def test_agg_figure_draws_on_its_own_canvas(tmp_path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    fig = figures.agg_figure((4.0, 3.0), layout="constrained")
    assert isinstance(fig.canvas, FigureCanvasAgg)
    assert type(fig.get_layout_engine()).__name__ == "ConstrainedLayoutEngine"
    fig.subplots().plot([0.0, 1.0], [0.0, 1.0])
    fig.savefig(tmp_path / "f.png", dpi=50)
    assert png_size(tmp_path / "f.png") == (200, 150)


def test_agg_figure_leaves_pyplot_alone(tmp_path):
    run_python("import sys\n"
               "from exo_afoftsmc.analysis.figures import agg_figure\n"
               f"agg_figure((2.0, 2.0)).savefig({str(tmp_path / 'g.png')!r})\n"
               "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported'\n", timeout=120)
    assert (tmp_path / "g.png").stat().st_size > 0
