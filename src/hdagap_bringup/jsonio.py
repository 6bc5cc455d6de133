"""Strict JSON for what the project writes: reports and the simulator's run result.

Python's ``json`` writes a non-finite float as ``Infinity`` or ``NaN``, which is not JSON (jq and
``JSON.parse`` refuse the file). An episode in which no agent ever came near the robot has an
infinite closest clearance, so everything written here goes through :func:`strict_json`: a
value that is not finite becomes ``null``, and numpy scalars become Python numbers.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np


def finite_or_null(value: Any) -> Any:
    """``value`` with numpy scalars as Python numbers and non-finite floats as ``None``."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: finite_or_null(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_null(v) for v in value]
    return value


def strict_json(document: Any, indent: int | None = None) -> str:
    """``document`` as strict JSON text (:func:`finite_or_null` applied first)."""
    return json.dumps(finite_or_null(document), indent=indent, allow_nan=False)


def read_run_result(path: Path) -> dict[str, Any]:
    """The simulator's ``result.json``, with the closest clearance that :func:`strict_json`
    wrote as ``null`` (no agent ever came near) back to infinity, as the in-process benchmark
    has it. Raises ``OSError`` or ``ValueError`` for a missing or unreadable file."""
    result: dict[str, Any] = json.loads(path.read_text())
    if result.get("min_clearance_m", 0.0) is None:
        result["min_clearance_m"] = math.inf
    return result
