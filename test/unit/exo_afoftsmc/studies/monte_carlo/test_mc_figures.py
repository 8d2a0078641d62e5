"""The Monte-Carlo figures: drawn without pyplot."""
from exo_afoftsmc.studies.monte_carlo.figures import boxplot_figure


def test_figures_leave_the_callers_matplotlib_state_alone(serial, tmp_path):
    """No pyplot in the library: the caller's backend and figure list are untouched."""
    import matplotlib
    import matplotlib.pyplot as plt

    before = matplotlib.get_backend()
    matplotlib.use("svg")
    try:
        boxplot_figure(serial.rows, tmp_path / "box.png")
        assert matplotlib.get_backend() == "svg" and plt.get_fignums() == []
    finally:
        matplotlib.use(before)
    assert (tmp_path / "box.png").read_bytes()[:4] == b"\x89PNG"
