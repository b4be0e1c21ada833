"""Conversion of user-given numbers with typed errors (never a bare ``ValueError``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from vinejax.errors import InputError


def float_array(value: Any, name: str) -> np.ndarray:
    """``value`` as a float64 array; :class:`InputError` naming ``name`` when it is not numbers
    (a string, a ragged list, ``None``)."""
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        shown = repr(value)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        raise InputError(f"{name} must be numbers, got {shown}") from None
