"""Field checks shared by the frozen config dataclasses (``EnvParams``, ``PlannerConfig``,
``TOLDConfig``, ``TrainConfig``, ``ReplayBuffer``).

Each check returns the value unchanged when it is acceptable and otherwise raises ``ValueError``
with the message ``"<Owner>.<field> must be <what>, got <repr>"`` (``check_instance``: a
``TypeError`` naming the type). A bool is never taken for an
int or a number (``True`` is an ``int`` to Python, but ``n_beams=True`` is a mistake), nor is a
string for a number.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from numbers import Real
from typing import TypeVar

import jax
import numpy as np

_T = TypeVar("_T")


def _fail(owner: str, name: str, what: str, value: object) -> ValueError:
    return ValueError(f"{owner}.{name} must be {what}, got {value!r}")


def is_number(value: object) -> bool:
    """True for a real Python or NumPy scalar that is not a bool (``np.float32`` included), or a
    concrete 0-d NumPy or JAX array of an int or float dtype (not a tracer, whose value is not
    known while tracing, nor the placeholders JAX puts in a pytree it lowers)."""
    if isinstance(value, bool | np.bool_):
        return False
    if isinstance(value, Real):
        return True
    concrete = isinstance(value, np.ndarray) or (
        isinstance(value, jax.Array) and not isinstance(value, jax.core.Tracer)
    )
    return (
        concrete
        and value.shape == ()
        and (np.issubdtype(value.dtype, np.integer) or np.issubdtype(value.dtype, np.floating))
    )


def check_int(
    owner: str,
    name: str,
    value: object,
    *,
    minimum: int | None = 1,
    maximum: int | None = None,
) -> int:
    """``value`` if it is a Python ``int`` (not a bool) in ``[minimum, maximum]``.

    ``minimum=1`` (the default) asks for a positive int; ``None`` leaves that side open.
    """
    if minimum is not None and maximum is not None:
        what = f"an int in [{minimum}, {maximum}]"
    elif minimum == 1:
        what = "a positive int"
    elif minimum is not None:
        what = f"an int >= {minimum}"
    elif maximum is not None:
        what = f"an int <= {maximum}"
    else:
        what = "an int"
    if (
        not isinstance(value, int)
        or isinstance(value, bool)
        or (minimum is not None and value < minimum)
        or (maximum is not None and value > maximum)
    ):
        raise _fail(owner, name, what, value)
    return value


def _describe_number(
    finite: bool,
    above: float | None,
    at_least: float | None,
    below: float | None,
    at_most: float | None,
) -> str:
    """What ``check_number`` asks for, in words: "a finite positive number", "a number in
    (0, 1]", "a finite number >= 0" ..."""
    low = high = None  # (interval bracket, comparison)
    if above is not None:
        low = (f"({above:g}", f"> {above:g}")
    if at_least is not None:
        low = (f"[{at_least:g}", f">= {at_least:g}")
    if below is not None:
        high = (f"{below:g})", f"< {below:g}")
    if at_most is not None:
        high = (f"{at_most:g}]", f"<= {at_most:g}")
    if low and high:  # two finite bounds: the value is finite too
        return f"a number in {low[0]}, {high[0]}"
    if above == 0 and at_least is None:
        return "a finite positive number" if finite else "a positive number"
    kind = "a finite number" if finite else "a number"
    bound = low or high
    return f"{kind} {bound[1]}" if bound else kind


def check_number(
    owner: str,
    name: str,
    value: object,
    *,
    finite: bool = False,
    above: float | None = None,
    at_least: float | None = None,
    below: float | None = None,
    at_most: float | None = None,
    allow_traced: bool = False,
    python_only: bool = False,
) -> object:
    """``value`` if it is a real number (``is_number``) that is finite where ``finite`` asks and
    satisfies each bound given: ``> above``, ``>= at_least``, ``< below``, ``<= at_most``. NaN
    fails every bound.

    ``allow_traced=True`` is for pytree leaves (``EnvParams``): a value that is not a scalar (a
    tracer, an array, a placeholder JAX puts in a tree) passes unchecked; bools and strings are
    still refused. ``python_only=True`` takes only Python ``int`` and ``float`` (``np.float64``,
    a ``float`` subclass, included): the numbers of configs that are written out as JSON.
    """
    if allow_traced and not isinstance(value, bool | np.bool_ | str | bytes | Real):
        return value
    if (
        not is_number(value)
        or (python_only and not isinstance(value, int | float))
        or (finite and not math.isfinite(value))
        or (above is not None and not value > above)
        or (at_least is not None and not value >= at_least)
        or (below is not None and not value < below)
        or (at_most is not None and not value <= at_most)
    ):
        what = _describe_number(finite, above, at_least, below, at_most)
        if python_only and is_number(value) and not isinstance(value, int | float):
            what += " (a Python int or float: the config is written as JSON)"
        raise _fail(owner, name, what, value)
    return value


def check_pair(
    owner: str,
    name: str,
    value: object,
    *,
    what: str = "a pair of numbers",
    finite: bool = False,
    above: float | None = None,
    at_least: float | None = None,
    python_only: bool = False,
) -> tuple[object, object]:
    """The two items of ``value``, a tuple or list of two real numbers (or, unless
    ``python_only``, an array of shape (2,)), each checked by ``check_number`` (with ``finite``,
    ``above``, ``at_least``, ``python_only``) under the name ``name[i]``. ``what`` says in the
    message what the pair holds."""
    is_sequence = isinstance(value, tuple | list)
    is_array = not python_only and getattr(value, "shape", None) == (2,)
    if not (is_sequence or is_array) or len(value) != 2:
        raise _fail(owner, name, what, value)
    first, second = (
        check_number(
            owner,
            f"{name}[{i}]",
            v,
            finite=finite,
            above=above,
            at_least=at_least,
            python_only=python_only,
        )
        for i, v in enumerate(value)
    )
    return first, second


def check_bool(owner: str, name: str, value: object) -> bool:
    """``value`` if it is a Python bool (not 0 / 1, not ``np.bool_``, not a string)."""
    if not isinstance(value, bool):
        raise _fail(owner, name, "a bool", value)
    return value


def check_choice(owner: str, name: str, value: _T, choices: Sequence[_T]) -> _T:
    """``value`` if it is one of ``choices``."""
    if value not in choices:
        raise _fail(owner, name, f"one of {tuple(choices)}", value)
    return value


def check_instance(owner: str, name: str, value: _T, kinds: tuple[type, ...]) -> _T:
    """``value`` if it is an instance of one of ``kinds`` (a nested config, say); otherwise a
    ``TypeError`` naming the field and the types it takes."""
    if not isinstance(value, kinds):
        wanted = " or ".join("None" if k is type(None) else k.__name__ for k in kinds)
        raise TypeError(f"{owner}.{name} must be of type {wanted}, got {type(value).__name__}")
    return value
