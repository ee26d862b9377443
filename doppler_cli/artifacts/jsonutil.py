"""JSON conversion shared by every artifact writer: numpy/Path values to plain JSON."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import PurePath
from typing import Any

import numpy as np


def to_jsonable(obj: Any) -> Any:
    """Return ``obj`` as plain JSON types (dict/list/str/int/float/bool/None).

    numpy arrays become (nested) lists, numpy scalars Python scalars, paths strings, tuples and
    sets lists (sets sorted, so the output does not depend on hash order). Floats are kept as
    Python floats, whose ``repr`` round-trips exactly (a float32 widens losslessly to float64).
    """
    if obj is None or isinstance(obj, (bool, str, int)):
        return obj
    if isinstance(obj, float):
        return obj
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return sorted((to_jsonable(v) for v in obj), key=lambda v: json.dumps(v, sort_keys=True))
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind == "S":
            return to_jsonable(np.char.decode(obj, "utf-8"))
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, PurePath):
        return str(obj)
    if isinstance(obj, bytes):
        return obj.decode("utf-8")
    # torch tensors and similar expose tolist(); avoid importing torch here.
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"cannot convert {type(obj).__name__} to JSON")


def canonical_json(obj: Any) -> str:
    """One canonical compact JSON text for ``obj`` (sorted keys), used for hashing."""
    return json.dumps(
        to_jsonable(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=False,
        allow_nan=True,
    )


def pretty_json(obj: Any) -> str:
    """Deterministic human-readable JSON (sorted keys, indent 2, trailing newline)."""
    return json.dumps(to_jsonable(obj), sort_keys=True, indent=2, ensure_ascii=False) + "\n"


def values_equal(a: Any, b: Any) -> bool:
    """Equality of JSON leaves where NaN equals NaN (so a NaN in both files is no difference)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, bool) or isinstance(b, bool):
        # JSON true and 1 are different values even though Python says True == 1.
        return type(a) is type(b) and a == b
    return a == b
