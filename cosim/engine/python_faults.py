"""What a Python FMU's code raised: the exception's type and text and the line of the FMU's own file.

A pythonfmu FMU turns an exception in its `do_step` (or another callback) into an Error or Fatal
status; the importer learns only the exception's repr, through the logger, in a category of its
own. In a process that hosts the FMU, the master wraps the slave class's callbacks once, so that
an exception also leaves its explanation here before it goes on to pythonfmu:
`RuntimeError: deliberate failure at t=0.2005 (pid.py:47 in do_step)`.

The wrapper is one more Python call per callback (about 0.05 µs on a 5 µs pythonfmu call, measured
in `hfv-cosim bench`) and changes nothing else: the exception is raised on as it was.
"""

from __future__ import annotations

import sys
import traceback
from pathlib import Path
from typing import Callable

CALLBACKS = ("do_step", "setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "terminate")
_WRAPPED = "__hfv_cosim_explained__"
_faults: dict[str, str] = {}  # instance name (unique in a master) -> the explanation
_wrapped: list[tuple[type, str, Callable]] = []  # (class, callback, the original), to unwrap
_active = True


def is_python_fmu(generation_tool: str | None) -> bool:
    """Whether a model description's generationTool is pythonfmu's."""
    return bool(generation_tool) and generation_tool.startswith("PythonFMU")


def explain(exc: BaseException) -> str:
    """'Type: text (file.py:47 in do_step)': the innermost frame in an FMU's own files (in its resources, not
    the pythonfmu package bundled there); without one, the innermost frame of all."""
    frames = traceback.extract_tb(exc.__traceback__)
    own = [f for f in frames if "/resources/" in f.filename and "/resources/pythonfmu/" not in f.filename]
    frame = (own or frames or [None])[-1]
    text = str(exc).strip().replace("\n", " ")
    where = f" ({Path(frame.filename).name}:{frame.lineno} in {frame.name})" if frame else ""
    return f"{type(exc).__name__}{': ' + text if text else ''}{where}"


def watch(resources: str, model_name: str) -> bool:
    """Wrap the callbacks of the slave class `model_name` of the FMU unpacked with these resources (once per
    class); False when its module is not loaded here (an FMU hosted by another interpreter)."""
    try:
        module = (Path(resources) / "slavemodule.txt").read_text().strip()
    except OSError:
        return False
    cls = getattr(sys.modules.get(module), model_name, None)
    if not isinstance(cls, type) or not _active:
        return False
    for name in CALLBACKS:
        method = getattr(cls, name, None)
        if method is None or getattr(method, _WRAPPED, False):
            continue
        _wrapped.append((cls, name, method))
        setattr(cls, name, _explaining(method))
    return True


def set_active(active: bool) -> None:
    """Wrap the callbacks of the FMUs instantiated from now on (the default), or not and unwrap every class
    wrapped so far (a benchmark measures what the wrapping costs)."""
    global _active
    _active = active
    if not active:
        while _wrapped:
            cls, name, method = _wrapped.pop()
            setattr(cls, name, method)


def _explaining(method: Callable) -> Callable:
    def call(self, *args):
        try:
            return method(self, *args)
        except BaseException as exc:
            _faults[getattr(self, "instance_name", "")] = explain(exc)
            raise

    setattr(call, _WRAPPED, True)
    call.__name__, call.__doc__ = method.__name__, method.__doc__
    return call


def take(instance_name: str) -> str | None:
    """The explanation of the last exception of the instance of this name, or None."""
    return _faults.get(instance_name)


def forget(instance_name: str) -> None:
    """Drop what an earlier instance of that name left (a new instance starts clean)."""
    _faults.pop(instance_name, None)
