"""Strict JSON for every report and summary the project writes.

RFC 8259 JSON has no NaN or Infinity, and strict parsers (JavaScript's ``JSON.parse``) reject
Python's bare ``NaN`` token; an undefined figure (an SPL with no success, a rate over no metres) is
written as ``null``. A module of its own, free of heavy imports, because the CLI's ``--json`` line
uses it on every command.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np


def _finite(obj: Any) -> Any:
    """``obj`` with numpy scalars made Python ones and NaN and ±inf made ``None``."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def strict_json(obj: Any, indent: int | None = 2, **kwargs) -> str:
    """``obj`` as strict JSON (RFC 8259, which has no NaN or Infinity): an undefined figure is
    written as ``null``, which Python reads back as ``None`` and JavaScript's ``JSON.parse`` accepts.
    ``kwargs`` go to :func:`json.dumps` (``sort_keys``, ``default``)."""
    return json.dumps(_finite(obj), indent=indent, allow_nan=False, **kwargs)
