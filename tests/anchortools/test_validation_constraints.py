"""The constraint types of anchortools.core._validation added for the baselines."""

from __future__ import annotations

import numpy as np
import pytest

from anchortools.core._validation import (AnyOf, Callable, InstanceOf, Interval, InvalidParameterError, Optional,
                                     Sequence, validate_params)

NON_NEGATIVE = Interval(0, None, "left")


def test_sequence():
    c = Sequence(NON_NEGATIVE)
    assert c.accepts([0.0, 1]) and c.accepts((2.5,)) and c.accepts(np.array([0.1, 0.2]))
    assert not c.accepts([]) and not c.accepts([1.0, -1.0]) and not c.accepts(1.0) and not c.accepts("ab")
    assert not c.accepts(np.zeros((2, 2)))
    assert Sequence(NON_NEGATIVE, min_len=0).accepts([])


def test_any_of_instance_of_callable():
    ridge = Optional(AnyOf((NON_NEGATIVE, Sequence(NON_NEGATIVE))))
    assert ridge.accepts(None) and ridge.accepts(0.1) and ridge.accepts([0.0, 1e-3])
    assert not ridge.accepts(-1.0) and not ridge.accepts([1e-3, -1.0])
    assert str(ridge) == "None or a number in [0, inf) or a sequence of at least 1 item(s), each a number in [0, inf)"
    flag = InstanceOf((bool, np.bool_), "True or False")
    assert flag.accepts(True) and flag.accepts(np.bool_(False)) and not flag.accepts(1) and str(flag) == "True or False"
    assert str(InstanceOf((int, str))) == "an instance of int or str"
    assert Callable().accepts(len) and Callable().accepts(lambda x: x) and not Callable().accepts("f")


def test_message_is_one_line_naming_the_parameter():
    with pytest.raises(InvalidParameterError) as info:
        validate_params("Model", {"f": "g"}, {"f": Callable()})
    assert str(info.value) == "The 'f' parameter of Model must be a callable. Got 'g' instead."
    assert isinstance(info.value, TypeError) and isinstance(info.value, ValueError)
