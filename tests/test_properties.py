"""Property tests (hypothesis) of invariants in SPEC: clipping, non-negativity, and the
adaptation law's Lyapunov decrease (paper Theorem 1) through the Python kernel."""

import mako_rs as mk
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 20), min_size=6, max_size=6), st.lists(finite, min_size=3, max_size=3),
       st.floats(2, 8), st.floats(3, 7))
def test_grn_states_stay_nonnegative_and_input_is_clipped(x, u, K, b1):
    p = mk.Plant("grn", [K, b1])
    x1 = p.step(x, u)
    assert np.all(x1 >= 0) and np.all(np.isfinite(x1))
    np.testing.assert_array_equal(x1, p.step(x, np.clip(u, 0, 1)))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4), finite)
def test_cartpole_input_clipping(x, u):
    p = mk.Plant("cartpole")
    np.testing.assert_array_equal(p.step(x, [u]), p.step(x, [np.clip(u, -20, 20)]))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.05, 1.95))
def test_nominal_law_never_increases_lyapunov(seed, alpha):
    rng = np.random.default_rng(seed)
    h, m, n = 6, 2, 3
    A, B, C = rng.normal(size=(h, h)) / 3, rng.normal(size=(h, m)), rng.normal(size=(n, h))
    Ah, Bh, Ch = A + rng.normal(size=A.shape), B + rng.normal(size=B.shape), C + rng.normal(size=C.shape)

    def V(Ah, Bh, Ch):
        return np.sum((A - Ah) ** 2) + np.sum((B - Bh) ** 2) + np.sum((C - Ch) ** 2)

    v = V(Ah, Bh, Ch)
    for _ in range(20):
        g0, u0 = rng.normal(size=h), rng.normal(size=m)
        g1 = A @ g0 + B @ u0
        Ah, Bh, Ch = mk.adapt(Ah, Bh, Ch, g0, u0, g1, C @ g1, alpha)
        v1 = V(Ah, Bh, Ch)
        assert v1 <= v * (1 + 1e-12) + 1e-12
        v = v1
