"""The one status convention (floorjax.core.status): bit flags in declaration order, names and messages back."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from floorjax.core.status import OK, StatusFlags
from floorjax.pcam import detector


def test_flags_are_powers_of_two_in_order_and_decode():
    st = StatusFlags("demo", A="first thing", B="second thing", C="third thing")
    assert OK == 0 and (st.A, st.B, st.C) == (1, 2, 4) and st.all == 7 and len(st) == 3
    assert st.names(0) == () and st.describe(0) == "ok"
    assert st.names(5) == ("A", "C") and st.messages(np.int32(6)) == ("second thing", "third thing")
    assert st.describe(jnp.asarray(2)) == "demo: second thing" and st.to_json(3) == ["A", "B"]


def test_flags_combine_inside_jit():
    st = StatusFlags("demo", LOW="x below 0", HIGH="x above 1")

    @jax.jit
    def status(x):
        return jnp.where(x < 0, st.LOW, 0) | jnp.where(x > 1, st.HIGH, 0)

    assert [st.names(s) for s in np.asarray(jax.vmap(status)(jnp.array([-1.0, 0.5, 2.0])))] == [("LOW",), (), ("HIGH",)]


def test_too_many_flags_is_an_error():
    with pytest.raises(ValueError, match="31"):
        StatusFlags("big", **{f"F{i}": "m" for i in range(32)})


def test_pcam_keeps_its_documented_bits():
    assert (detector.DARK_SAMPLE, detector.ALL_FLOOR, detector.NO_FLOOR_BUT_SAMPLE, detector.CLIPPED) == (1, 2, 4, 8)
    assert detector.STATUS.names(detector.ALL_FLOOR | detector.CLIPPED) == ("ALL_FLOOR", "CLIPPED")
