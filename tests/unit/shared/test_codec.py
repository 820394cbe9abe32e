"""The one codec: numpy arrays survive as raw bytes, garbage is refused with a reason."""

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from shared import codec

DTYPES = st.sampled_from(["<f8", "<f4", "<i8", "<i4", "<u2", "|u1", "|b1", ">f8"])


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_arrays_round_trip_with_dtype_and_shape(data):
    dtype = np.dtype(data.draw(DTYPES))
    shape = data.draw(hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=6))
    arr = data.draw(hnp.arrays(dtype, shape))
    back = codec.decode(codec.encode({"a": arr, "nested": {"b": [arr, 1, "x"]}}))
    for got in (back["a"], back["nested"]["b"][0]):
        assert got.dtype == arr.dtype and got.shape == arr.shape
        np.testing.assert_array_equal(got, arr)


@given(
    st.dictionaries(
        st.text(max_size=8).filter(lambda key: key != "__nd__"),  # the arrays' key: below
        st.one_of(
            st.integers(-(2**63), 2**64 - 1),
            st.floats(allow_nan=False),
            st.text(),
            st.booleans(),
            st.none(),
        ),
    )
)
def test_plain_maps_round_trip(message):
    assert codec.decode(codec.encode(message)) == message


def test_arrays_travel_as_bytes_not_lists():
    arr = np.arange(1000, dtype=np.float64)
    raw = msgpack.unpackb(codec.encode({"a": arr}), raw=False)
    assert isinstance(raw["a"]["data"], bytes) and len(raw["a"]["data"]) == 8000


@pytest.mark.parametrize(
    "payload, reason",
    [
        (b"\xc1\xc1garbage", "not msgpack"),
        (msgpack.packb([1, 2, 3]), "must be a map"),
        (
            msgpack.packb({"a": {"__nd__": True, "dtype": "<f8", "shape": [3], "data": b"\0" * 7}}),
            "does not match",
        ),
        (
            msgpack.packb({"a": {"__nd__": True, "dtype": "|O", "shape": [1], "data": b"\0" * 8}}),
            "not allowed",
        ),
        (b"\x80" + b"\0" * 20, "not msgpack"),
        (msgpack.packb({"window": {"__nd__": 1}}), "'__nd__' must be true"),
    ],
)
def test_garbage_is_refused_with_a_reason(payload, reason):
    with pytest.raises(codec.CodecError, match=reason):
        codec.decode(payload)


@pytest.mark.parametrize("dtype", ["f8," * 200_000, "<f8,<f8", "V8", "U3", 8, None, ["<f8"]])
def test_an_array_dtype_off_the_bus_is_checked_before_numpy_parses_it(dtype):
    """A structured dtype string of a few MB kept np.dtype (and the service) busy for seconds;
    the refusal does not echo it either."""
    array = {"__nd__": True, "dtype": dtype, "shape": [1], "data": b"\0" * 8}
    with pytest.raises(codec.CodecError, match="is not allowed") as err:
        codec.decode(msgpack.packb({"a": array}))
    assert len(str(err.value)) < 200


def test_too_deep_a_nesting_says_so():
    with pytest.raises(codec.CodecError, match="nested too deeply"):
        codec.decode(b"\x81\xa1a" + b"\x91" * 100_000 + b"\xc0")


def test_size_limit():
    with pytest.raises(codec.CodecError, match="exceeds"):
        codec.decode(b"\0" * 101, max_bytes=100)


def test_object_arrays_cannot_be_sent():
    with pytest.raises(TypeError):
        codec.encode({"a": np.array([object()])})


@pytest.mark.parametrize("message", [{"__nd__": True}, {"a": [{"__nd__": 1}]}])
def test_a_map_carrying_the_array_key_is_refused_naming_it(message):
    """{"__nd__": True} came back as a malformed array: hypothesis found it."""
    with pytest.raises(TypeError, match="'__nd__' is reserved"):
        codec.encode(message)
