"""A short soak per system (benchmarks/soak.py runs the 1e5-step version): every input
finite and in the box over several episodes at random settings, and no memory growth."""

import mako_rs as mk
import pytest
from helpers import load_script

pytestmark = pytest.mark.slow  # soak runs (make test-fast leaves them out)

soak = load_script("benchmarks/soak.py").soak


@pytest.mark.parametrize("system", mk.SYSTEMS)
def test_short_soak(system):
    r = soak(system, steps=3000, block=1000, quiet=True)
    assert r["episodes"] >= 5
    assert r["rss_growth_mb"] < 20, r["blocks"]
