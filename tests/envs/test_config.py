"""envs.config.check_bounds: types, finiteness, bounds and choices from the field annotations and metadata."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pytest

from envs.config import ConfigError, check_bounds


@dataclass(frozen=True)
class Inner:
    """Validates nothing itself: the check_bounds of the config holding it does."""

    rate: float = field(default=1.0, metadata={"min": 0.0})


@dataclass(frozen=True)
class Holder:
    count: int = field(default=2, metadata={"min": 1})
    scale: float = 0.5
    flag: bool = False
    name: str = field(default="a", metadata={"choices": ("a", "b")})
    limit: float | None = None
    size: tuple[int, int] = field(default=(4, 3), metadata={"min": 1})
    offsets: tuple[float, ...] = field(default=(0.0,), metadata={"items": {"min": -1.0, "max": 1.0}})
    span: tuple[float, float] = field(default=(0.0, 1.0), metadata={"range": True})
    inner: Inner = field(default_factory=Inner)

    def __post_init__(self):
        check_bounds(self)


def test_defaults_pass():
    Holder()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"count": 2.5}, "count = 2.5 must be an integer"),
        ({"count": True}, "count = True must be an integer"),
        ({"count": "3"}, "count = '3' must be an integer"),
        ({"count": 0}, "count = 0 must be at least 1"),
        ({"scale": math.nan}, "scale = nan must be a finite number"),
        ({"scale": -math.inf}, "scale = -inf must be a finite number"),
        ({"scale": "x"}, "scale = 'x' must be a number"),
        ({"scale": False}, "scale = False must be a number"),
        ({"flag": 1}, "flag = 1 must be true or false"),
        ({"name": "c"}, "name = 'c' is not one of: a, b"),
        ({"name": 3}, "name = 3 must be a string"),
        ({"limit": math.nan}, "limit = nan must be a finite number"),
        ({"size": (4, 3, 2)}, r"size = \(4, 3, 2\) must have 2 values"),
        ({"size": (4.5, 3)}, r"size\[0\] = 4.5 must be an integer"),
        ({"size": (4, 0)}, r"size\[1\] = 0 must be at least 1"),
        ({"size": 4}, "size = 4 must be a list/tuple"),
        ({"offsets": (0.0, math.nan)}, r"offsets\[1\] = nan must be a finite number"),
        ({"offsets": (2.0,)}, r"offsets\[0\] = 2.0 must be in \[-1.0, 1.0\]"),
        ({"span": (1.0, 0.0)}, "low end is above high end"),
        ({"inner": Inner(rate=math.nan)}, "inner.rate = nan must be a finite number"),
        ({"inner": Inner(rate=-1.0)}, "inner.rate = -1.0 must be at least 0.0"),
    ],
)
def test_bad_values_are_one_line_errors_naming_the_field(kwargs, message):
    with pytest.raises(ConfigError, match=message) as err:
        Holder(**kwargs)
    assert "\n" not in str(err.value)


def test_good_values_pass():
    Holder(count=1, scale=3, limit=0.1, size=[8, 6], offsets=(), inner=Inner(0.0))
