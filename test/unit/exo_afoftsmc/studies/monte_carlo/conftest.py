"""The small study several Monte-Carlo tests read, run once."""
import pytest

from exo_afoftsmc.studies.monte_carlo.execution import run_study
from exo_afoftsmc.studies.monte_carlo.study import Study
from mc_helpers import N, SHORT


@pytest.fixture(scope="session")
def study():
    return Study(seed=7, n=N, duration=SHORT)


@pytest.fixture(scope="session")
def serial(study):
    return run_study(study, workers=1, sweep=False, show_progress=False)
