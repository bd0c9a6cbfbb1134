"""Input checks and JSON conversion shared by the granviz modules.

Every public function of granviz checks its arguments at the boundary with
these, so one kind of mistake gives one message everywhere: a
:class:`ValueError` that names the argument and says what was expected.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["json_safe", "finite_array", "positive_float", "positive_int"]

#: Shapes named in the messages of :func:`finite_array`, by dimension.
SHAPE_WORDS = {1: "(N,)", 2: "(T, N)", 3: "(T, N, 3)"}


def json_safe(x, *, keep_inf=True):
    """``x`` made writable as strict JSON.

    NaN becomes None; +-inf becomes "inf"/"-inf" (or None with
    ``keep_inf=False``); numpy scalars and arrays become plain Python;
    dict keys become strings. Works through nested dicts, lists and tuples.
    """
    if isinstance(x, dict):
        return {str(k): json_safe(v, keep_inf=keep_inf) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v, keep_inf=keep_inf) for v in x]
    if isinstance(x, np.ndarray):
        return [json_safe(v, keep_inf=keep_inf) for v in x.tolist()]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float):
        if math.isnan(x):
            return None
        if math.isinf(x):
            if not keep_inf:
                return None
            return "inf" if x > 0 else "-inf"
    return x


def finite_array(x, name, ndims, shape_words=SHAPE_WORDS):
    """``x`` as a float array with ``ndim`` in ``ndims``, not empty, no NaN or inf.

    Parameters
    ----------
    x : array_like
    name : str
        Argument name for the message.
    ndims : tuple of int
        Allowed numbers of dimensions.
    shape_words : dict, optional
        How each allowed dimension is named in the message.
    """
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array ({exc})") from None
    if arr.ndim not in ndims:
        shapes = " or ".join(shape_words.get(d, f"{d}-d") for d in ndims)
        raise ValueError(f"{name} must have shape {shapes}, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} is empty (shape {arr.shape})")
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise ValueError(f"{name} contains {bad} NaN or infinite value(s)")
    return arr


def positive_float(x, name):
    """``x`` as a finite float > 0."""
    try:
        val = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {x!r}") from None
    if not (math.isfinite(val) and val > 0.0):
        raise ValueError(f"{name} must be a positive finite number, got {x!r}")
    return val


def positive_int(x, name, minimum=1):
    """``x`` as an int >= ``minimum`` (bools refused)."""
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or int(x) < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {x!r}")
    return int(x)
