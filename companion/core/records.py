"""Cheap construction of the per-step frozen dataclasses (pure).

A frozen dataclass's generated ``__init__`` sets each field through ``object.__setattr__`` (about 1.1 us
for ten fields); the control step builds five such records every tick. :func:`build` makes the same
object (same fields, still frozen: assignment raises) by filling its ``__dict__`` directly, about twice as
fast (:func:`rebuild` copies one with some fields replaced). It is for the step's state and output
records only, whose fields are all plain ``init`` fields without ``__post_init__``; :func:`build` checks
nothing, so a test compares its objects with ``__init__``'s.
"""

from __future__ import annotations

from typing import Any, TypeVar

T = TypeVar("T")

_new = object.__new__


def build(cls: type[T], **fields: Any) -> T:
    """``cls(**fields)`` without running the dataclass ``__init__`` (every field must be given)."""
    obj = _new(cls)
    obj.__dict__.update(fields)
    return obj


def rebuild(record: T, **fields: Any) -> T:
    """``dataclasses.replace(record, **fields)`` for such a record, without its ``__init__`` (the fields
    given replace the record's; nothing is checked)."""
    obj = _new(type(record))
    values = obj.__dict__
    values.update(record.__dict__)
    values.update(fields)
    return obj
