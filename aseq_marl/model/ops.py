"""Two interchangeable math backends, so each equation is written once.

The payoff (eq5–eq14), kinematics (eq1–eq4) and path geometry are written
against an ``ops`` object. :data:`SCALAR` uses the ``math`` module on Python
floats (fast for the one joint action the env plays each step);
:data:`ARRAY` uses numpy on arrays (the n_ego x n_target look-ahead of the
game, eq15–eq17). Tests check that both give the same numbers.

``where(c, x, y)`` evaluates both branches, so every branch must be safe for
every input (no division by zero, no ``inf - inf``).
"""

from __future__ import annotations

import functools
import math

import numpy as np


class _ScalarOps:
    inf = math.inf
    exp = staticmethod(math.exp)
    sqrt = staticmethod(math.sqrt)
    hypot = staticmethod(math.hypot)
    cos = staticmethod(math.cos)
    sin = staticmethod(math.sin)
    atan2 = staticmethod(math.atan2)
    abs = staticmethod(abs)

    @staticmethod
    def minimum(x, y):
        return x if x < y else y

    @staticmethod
    def maximum(x, y):
        return x if x > y else y

    @staticmethod
    def where(c, x, y):
        return x if c else y

    @staticmethod
    def clip(x, lo, hi):
        return lo if x < lo else (hi if x > hi else x)

    largest = staticmethod(max)
    """elementwise maximum of several values"""

    @staticmethod
    def sigmoid(z):
        """logistic function, without overflow for any float"""
        if z >= 0.0:
            return 1.0 / (1.0 + math.exp(-z))
        e = math.exp(z)
        return e / (1.0 + e)


class _ArrayOps:
    inf = np.inf
    exp = staticmethod(np.exp)
    sqrt = staticmethod(np.sqrt)
    hypot = staticmethod(np.hypot)
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    atan2 = staticmethod(np.arctan2)
    abs = staticmethod(np.abs)
    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)
    where = staticmethod(np.where)

    @staticmethod
    def largest(*xs):
        """elementwise maximum of several (broadcastable) arrays"""
        return functools.reduce(np.maximum, xs)

    @staticmethod
    def sigmoid(z):
        """logistic function, without overflow: the scalar branches, elementwise"""
        e = np.exp(-np.abs(z))
        return np.where(z >= 0.0, 1.0 / (1.0 + e), e / (1.0 + e))

    @staticmethod
    def clip(x, lo, hi):
        # two ufuncs are several times faster than np.clip on small arrays
        return np.minimum(np.maximum(x, lo), hi)


SCALAR = _ScalarOps()
ARRAY = _ArrayOps()
