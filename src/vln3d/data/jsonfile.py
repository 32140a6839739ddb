"""Reading JSON input files with errors that name the file; non-finite numbers are refused.

Python's json accepts ``NaN``, ``Infinity`` and ``-Infinity`` (not JSON) and turns ``1e999`` into
inf; a NaN in a graph pose then became garbage points with exit 0. Here each is an error, and
:func:`finite_number` checks values that came from elsewhere.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from vln3d.errors import DataError


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows")


def _finite_float(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise ValueError(f"{text} overflows a float")
    return v


def loads_finite(text: str) -> Any:
    """``json.loads`` that raises ValueError on NaN, Infinity and numbers that overflow."""
    return json.loads(text, parse_constant=_refuse_constant, parse_float=_finite_float)


def finite_number(value: Any) -> bool:
    """An int or a finite float (not a bool)."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def read_json(path: Path, missing: str) -> Any:
    """The parsed file; a DataError saying ``missing`` when it does not exist, or naming the file
    when it cannot be read or parsed (non-finite numbers included)."""
    try:
        return loads_finite(Path(path).read_text())
    except FileNotFoundError:
        raise DataError(missing) from None
    except (OSError, ValueError, UnicodeDecodeError, RecursionError) as e:
        raise DataError(f"{path}: not readable JSON ({e})") from None
