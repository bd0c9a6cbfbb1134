"""Argument types and the error type shared by the ``granviz`` sub-commands.

An argument type turns one word of the command line into a value or raises
:class:`argparse.ArgumentTypeError`, which argparse prints as one line
naming the option; :class:`CommandError` is what a sub-command raises for
any other bad input (one line, exit status 2).
"""

from __future__ import annotations

import argparse
import math

__all__ = ["CommandError", "st_value", "positive_float", "positive_int", "number"]


class CommandError(Exception):
    """An error a sub-command reports as one line, with exit status 2."""


def st_value(text):
    """St': a number >= 0, or ``inf`` (paper run (e))."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a number: {text!r} (use 'inf' for St' = inf)") from None
    if math.isnan(x) or x < 0:
        raise argparse.ArgumentTypeError(f"St' must be >= 0 (or inf), got {text!r}")
    return x


def positive_float(text):
    """A finite number > 0."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return x


def positive_int(text):
    """An integer >= 1."""
    try:
        x = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if x < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return x


def number(text):
    """Any number, ``inf`` included; the parameters check its range."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r} (use 'inf' for run e)") from None
