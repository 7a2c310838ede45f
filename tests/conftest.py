import os

import pytest
import torch as th

os.environ.setdefault("MPLBACKEND", "Agg")
th.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    th.manual_seed(0)


@pytest.hookimpl(tryfirst=True)  # before pytest's own -m selection reads the markers
def pytest_collection_modifyitems(items):
    """A ``heavy`` test is also ``slow``: the quick suite (``-m "not slow"``) leaves it out, CI runs it,
    and the mutation runs (``-m "not slow or heavy"``) keep it."""
    for item in items:
        if item.get_closest_marker("heavy") is not None:
            item.add_marker(pytest.mark.slow)
