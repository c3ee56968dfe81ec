"""Argument checking for public constructors: a misspelt option or a bad count fails, naming itself.

A constructor that forwards ``**kwargs`` to a parent (``TGPPOLoss`` -> ``ClipPPOLoss``) would
otherwise accept ``betta=0.1`` silently, and one with an explicit signature raises Python's
``unexpected keyword argument`` without saying what *is* accepted. :func:`check_positive_int` is the
one check of the counts (dimensions, epochs, steps) that must be integers ``>= 1``.
"""

from __future__ import annotations

import difflib
import functools
import inspect
from collections.abc import Callable, Iterable
from typing import Any

__all__ = ["check_kwargs", "check_positive_int", "signature_keywords", "strict_kwargs"]

_KEYWORD_KINDS = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)


def signature_keywords(*functions: Callable) -> frozenset[str]:
    """Names that ``functions`` accept by keyword (without ``self`` and ``**kwargs``).

    Examples:
        >>> def f(self, a, *, b=1, **kwargs): ...
        >>> sorted(signature_keywords(f))
        ['a', 'b']
    """
    names: set[str] = set()
    for fn in functions:
        for p in inspect.signature(fn).parameters.values():
            if p.kind in _KEYWORD_KINDS and p.name != "self":
                names.add(p.name)
    return frozenset(names)


def check_positive_int(name: str, value: Any, *, allow_none: bool = False) -> Any:
    """Returns ``value`` if it is an ``int`` ``>= 1`` (a ``bool`` is not), or ``None`` if allowed.

    Raises:
        ValueError: naming ``name`` and the value.

    Examples:
        >>> check_positive_int("num_epochs", 4)
        4
        >>> check_positive_int("num_epochs", True)
        Traceback (most recent call last):
        ...
        ValueError: num_epochs must be an integer >= 1, got True.
        >>> check_positive_int("num_actions", 0, allow_none=True)
        Traceback (most recent call last):
        ...
        ValueError: num_actions must be an integer >= 1 or None, got 0.
    """
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1{' or None' if allow_none else ''}, got {value!r}.")
    return value


def check_kwargs(
    owner: str, kwargs: Iterable[str], accepted: Iterable[str], hints: dict[str, str] | None = None
) -> None:
    """Raises ``TypeError`` for the first name in ``kwargs`` not in ``accepted``.

    The message names the argument, a close match if there is one, an optional hint for known
    misplacements (``hints[name]``), and the accepted names.

    Examples:
        >>> check_kwargs("Loss", ["betta"], ["beta", "clip_epsilon"])
        Traceback (most recent call last):
        ...
        TypeError: Loss got an unexpected keyword argument 'betta' (did you mean 'beta'?). Accepted keyword arguments: beta, clip_epsilon.
    """
    accepted = sorted(set(accepted))
    for name in kwargs:
        if name in accepted:
            continue
        msg = f"{owner} got an unexpected keyword argument {name!r}"
        close = difflib.get_close_matches(name, accepted, n=1)
        if close:
            msg += f" (did you mean {close[0]!r}?)"
        msg += "."
        if hints and name in hints:
            msg += " " + hints[name]
        raise TypeError(f"{msg} Accepted keyword arguments: {', '.join(accepted)}.")


def strict_kwargs(
    *forwarded_to: Callable, hints: dict[str, str] | None = None
) -> Callable[[Callable], Callable]:
    """Decorates ``__init__`` (or a factory) to check its keyword arguments before it runs.

    Accepted: the function's own keyword parameters plus those of every function in
    ``forwarded_to`` (where its ``**kwargs`` go).

    Examples:
        >>> class A:
        ...     @strict_kwargs()
        ...     def __init__(self, *, std: float = 1.0): ...
        >>> A(stdd=0.1)
        Traceback (most recent call last):
        ...
        TypeError: A got an unexpected keyword argument 'stdd' (did you mean 'std'?). Accepted keyword arguments: std.
    """

    def decorate(fn: Callable) -> Callable:
        accepted = signature_keywords(fn, *forwarded_to)
        is_method = next(iter(inspect.signature(fn).parameters), None) == "self"

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            if is_method:
                owner = type(args[0]).__name__
            else:
                owner = f"{fn.__name__}()"
            check_kwargs(owner, kwargs, accepted, hints)
            return fn(*args, **kwargs)

        wrapper.accepted_kwargs = accepted  # type: ignore[attr-defined]
        return wrapper

    return decorate
