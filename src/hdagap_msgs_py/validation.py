"""Range checks of the parameter dataclasses, naming every bad field (pure).

Each parameter dataclass states its bounds once, in ``__post_init__``::

    require(self, "detector", agent_radius_m=POSITIVE, min_beams=at_least(3))

and a bad value raises :class:`InvalidParametersError`, which says which fields are wrong, what
they should be and what they are. The bringup maps the fields onto ROS parameter names (and
command-line flags), so the user reads ``parameter 'detector.agent_radius_m' of node 'tracking':
must be > 0, got -0.05``. A NaN fails every bound (every comparison with it is false).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Bound:
    """What a field must satisfy.

    Attributes:
        description: the condition in words, completing "must be ...".
        holds: the test; it must return ``False`` (not raise) for NaN.
    """

    description: str
    holds: Callable[[Any], bool]


POSITIVE = Bound("> 0", lambda v: v > 0)
NON_NEGATIVE = Bound(">= 0", lambda v: v >= 0)
NON_POSITIVE = Bound("<= 0", lambda v: v <= 0)
OPEN_UNIT_INTERVAL = Bound("in (0, 1)", lambda v: 0 < v < 1)
INCREASING_PAIR = Bound("a pair (low, high) with low < high", lambda v: len(v) == 2 and v[0] < v[1])


def at_least(low: float, what: str | None = None) -> Bound:
    """``>= low`` (``what`` names ``low`` when it is another field)."""
    description = f">= {low!r}" if what is None else f">= {what} ({low!r})"
    return Bound(description, lambda v: v >= low)


def at_most(high: float, what: str | None = None) -> Bound:
    """``<= high`` (``what`` names ``high`` when it is another field)."""
    description = f"<= {high!r}" if what is None else f"<= {what} ({high!r})"
    return Bound(description, lambda v: v <= high)


def in_range(low: float, high: float) -> Bound:
    """``low <= value <= high``."""
    return Bound(f"in [{low!r}, {high!r}]", lambda v: low <= v <= high)


def one_of(*choices: str) -> Bound:
    """One of the given strings."""
    return Bound(f"one of {', '.join(choices)}", lambda v: v in choices)


class InvalidParametersError(ValueError):
    """Fields of a parameter dataclass are out of range.

    Attributes:
        what: the dataclass in words (``detector``, ``scenario 'paper-20'``).
        problems: field -> ``must be ..., got ...``, in declaration order.
    """

    def __init__(self, what: str, problems: dict[str, str]) -> None:
        self.what = what
        self.problems = problems
        super().__init__(
            f"invalid {what} parameter(s): " + "; ".join(f"{k} {p}" for k, p in problems.items())
        )


def require(obj: Any, what: str, **bounds: Bound) -> None:
    """Check fields of ``obj`` against their bounds.

    Args:
        obj: the dataclass instance (its fields are read by name).
        what: how the error names it.
        **bounds: field name -> its bound.

    Raises:
        InvalidParametersError: naming every field out of its bound (also a value that cannot be
            compared, e.g. a string for a number).
    """
    problems = {}
    for name, bound in bounds.items():
        value = getattr(obj, name)
        try:
            ok = bool(bound.holds(value))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            problems[name] = f"must be {bound.description}, got {value!r}"
    if problems:
        raise InvalidParametersError(what, problems)
