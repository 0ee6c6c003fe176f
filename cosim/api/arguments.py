"""The API's arguments checked and made plain before anything runs: numbers (NumPy's included), names,
paths, lists. Each check raises InputError naming the argument, in one line."""

from __future__ import annotations

import math
import numbers
import os
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from .errors import InputError


def number(name: str, value: Any, *, integer: bool = False, low: float = 0.0, strict: bool = True,
           high: float | None = None) -> int | float | None:
    """value as a plain int or float (a NumPy scalar too), checked against its bounds; None stays None."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise InputError(f"{name}: {value!r} is not {'a whole number' if integer else 'a number'}")
    if integer:
        if not isinstance(value, numbers.Integral):
            if not (math.isfinite(float(value)) and float(value).is_integer()):
                raise InputError(f"{name}: {value!r} is not a whole number")
        value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise InputError(f"{name}: {value} is not a finite number")
    if value < low or (strict and value == low):
        raise InputError(f"{name}: must be {'>' if strict else '>='} {low:g}, got {value!r}")
    if high is not None and value > high:
        raise InputError(f"{name}: must be <= {high:g}, got {value!r}")
    return value


def plain(value: Any) -> Any:
    """A parameter's value as the master takes it: NumPy scalars as int, float or bool."""
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.str_):
        return str(value)
    return value


def text(name: str, value: Any, *, optional: bool = True) -> str | None:
    """A name or a path (str or os.PathLike) as a str; None stays None where it is optional."""
    if value is None:
        if optional:
            return None
        raise InputError(f"{name}: is required (a name or a path), got None")
    if isinstance(value, (str, os.PathLike)):
        out = os.fspath(value)
        if isinstance(out, bytes):
            out = os.fsdecode(out)
        if not out.strip():
            raise InputError(f"{name}: is empty")
        return out
    raise InputError(f"{name}: expected a name or a path (str or Path), got {type(value).__name__} {value!r}")


def folder(name: str, value: Any) -> Path | None:
    """An output or build folder (str or Path), made if it is not there yet."""
    out = text(name, value)
    if out is None:
        return None
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise InputError(f"{name}: {path} is a file, not a folder")
    try:  # made now (the call would make it): a place where it cannot be is said before anything runs
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{name}: {path} cannot be made ({exc.strerror or exc})") from None
    if not os.access(path, os.W_OK):
        raise InputError(f"{name}: {path} is not writable")
    return path


def names(name: str, value: Any, *, choices: Iterable[str] | None = None, all_word: str | None = None) -> list[str]:
    """A string ('a,b' or one name) or a sequence of names (str or Path) as a list; `all_word` ('all') means
    every choice."""
    if isinstance(value, (str, os.PathLike)):
        items = [s.strip() for s in os.fspath(value).split(",") if s.strip()]
    elif isinstance(value, Iterable):
        items = [text(name, v, optional=False) for v in value]
    else:
        raise InputError(f"{name}: expected a name or a list of names, got {type(value).__name__} {value!r}")
    choices = list(choices) if choices is not None else None
    if all_word is not None and items == [all_word] and choices is not None:
        return choices
    if not items:
        raise InputError(f"{name}: is empty")
    if choices is not None:
        for item in items:
            if item not in choices:
                raise InputError(f"{name}: {item!r} is not one of {', '.join(choices)}"
                                 + (f" (or '{all_word}')" if all_word else ""))
    return items


def choice(name: str, value: Any, choices: Iterable[str]) -> str | None:
    """One of `choices`, or None."""
    if value is None:
        return None
    choices = list(choices)
    if not isinstance(value, str) or value not in choices:
        raise InputError(f"{name}: must be {' or '.join(choices)}, got {value!r}")
    return value


def parameters(value: Any) -> dict[str, dict]:
    """{'fmu.variable': value} (or {fmu: {variable: value}}) as {fmu: {variable: plain value}}."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise InputError(f"parameters: expected a dict {{'FMU.VARIABLE': value}}, got {type(value).__name__}")
    out: dict[str, dict] = {}
    for key, item in value.items():
        if isinstance(item, dict):
            out.setdefault(str(key), {}).update({str(k): _parameter(f"{key}.{k}", v) for k, v in item.items()})
            continue
        fmu, dot, var = str(key).partition(".")
        if not (dot and fmu and var):
            raise InputError(f"parameters: expected 'FMU.VARIABLE', got {key!r}")
        out.setdefault(fmu, {})[var] = _parameter(str(key), item)
    return out


def _parameter(key: str, value: Any) -> Any:
    value = plain(value)
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"parameters {key}: {value} is not finite")
    if not isinstance(value, (bool, int, float, str)):
        raise InputError(f"parameters {key}: {value!r} is not a number, a Boolean or a string")
    return value
