"""The native window enumeration against a plain-Python reference."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smgraph import _native


def reference_windows(samples, frames, length, stride, start_min, start_max):
    starts = range(start_min, start_max + 1, stride)
    return np.array([(s, t) for s in range(samples) for t in starts], dtype=np.uint32).reshape(
        -1, 2
    )


@given(
    samples=st.integers(0, 6),
    frames=st.integers(1, 40),
    length=st.integers(1, 40),
    stride=st.integers(1, 7),
    data=st.data(),
)
@settings(deadline=None)
def test_windows_match_reference(samples, frames, length, stride, data):
    if length > frames:
        with pytest.raises(ValueError, match="do not fit"):
            _native.windows(samples, frames, length, stride)
        return
    start_max = data.draw(st.integers(0, frames - length))
    start_min = data.draw(st.integers(0, start_max))
    got = _native.windows(samples, frames, length, stride, start_min, start_max)
    want = reference_windows(samples, frames, length, stride, start_min, start_max)
    assert got.dtype == np.uint32
    np.testing.assert_array_equal(got, want)


def test_bad_arguments_raise_value_error():
    with pytest.raises(ValueError, match="stride"):
        _native.windows(2, 10, 3, stride=0)
    with pytest.raises(ValueError, match="length"):
        _native.windows(2, 10, 0)
