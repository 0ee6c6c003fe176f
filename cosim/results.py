"""Result files written atomically: a reader sees the old file or the whole new one, never a part."""

from __future__ import annotations

import json
import math
import os
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator

import numpy as np

from .master import RunResult


@contextmanager
def atomic_file(path: Path | str, mode: str = "w") -> Iterator[IO]:
    """Open a temporary file beside `path`; on success it replaces `path`, on failure it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_csv(path: Path | str, result: RunResult) -> Path:
    """time and the recorded variables, one row per recorded communication point (fmpy.util.read_csv reads it)."""
    path = Path(path)
    data = np.column_stack([result.time, result.values]) if len(result.time) else np.zeros((0, 1 + len(result.names)))
    with atomic_file(path) as f:
        f.write(",".join(["time", *result.names]) + "\n")
        np.savetxt(f, data, delimiter=",", fmt="%.17g")
    return path


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def write_json(path: Path | str, data: dict) -> Path:
    """A JSON file, NaN and Inf as null (strict JSON)."""
    path = Path(path)
    with atomic_file(path) as f:
        json.dump(_json_safe(data), f, indent=2, allow_nan=False)
        f.write("\n")
    return path
