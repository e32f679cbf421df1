"""The env layer's own error type (one line, naming what is wrong)."""

from __future__ import annotations


class EnvError(ValueError):
    """An env was called with an invalid argument: an action that is not an index of its
    ``Discrete`` space, ``actions`` that are not a mapping, bad ``reset`` options or seed.

    A subclass of :class:`ValueError`, so callers catching that keep working."""
