"""Fixtures of the bag tests: a 1 kHz stream and a bag of it per chunk compression. This folder
goes on ``sys.path`` with this file, so the tests import ``bag_samples``."""
from __future__ import annotations

import pytest

from bag_samples import make_stream, write_bag


@pytest.fixture(scope="module")
def stream():
    return make_stream(1500)


@pytest.fixture(params=["zstd", "none"])
def bag(request, tmp_path, stream):
    return write_bag(tmp_path / "run1", stream, compression=request.param,
                     chunk_size=32 * 1024), request.param
