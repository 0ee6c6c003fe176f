"""What a Python FMU's code raised: the exception's type and text and the line of the FMU's own file.

A pythonfmu FMU turns an exception in its `do_step` (or another callback) into an Error or Fatal
status; the importer learns only the exception's repr, through the logger, in a category of its
own. In a process that hosts the FMU, the master wraps the slave class's callbacks once, so that
an exception also leaves its explanation here before it goes on to pythonfmu:
`RuntimeError: deliberate failure at t=0.2005 (pid.py:47 in do_step)`.

The wrapper is one more Python call per callback, with the callback's own parameters (`hfv-cosim
bench` measures it: `call_overhead_ns`), and changes nothing else: the exception is raised on as it was.
"""

from __future__ import annotations

import functools
import inspect
import sys
import time
import traceback
from pathlib import Path
from typing import Callable

CALLBACKS = ("do_step", "setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "terminate")
_WRAPPED = "__hfv_cosim_explained__"
_faults: dict[str, str] = {}  # instance name (unique in a master) -> the explanation
_wrapped: list[tuple[type, str, Callable | None]] = []  # (class, callback, its own original or None), to unwrap
_active = True


def is_python_fmu(generation_tool: str | None) -> bool:
    """Whether a model description's generationTool is pythonfmu's."""
    return bool(generation_tool) and "PythonFMU" in generation_tool  # ours say 'hfv-cosim 0.2.0 (PythonFMU 0.7.0)'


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
        method = inspect.getattr_static(cls, name, None)
        if not inspect.isfunction(method) or getattr(method, _WRAPPED, False):  # a plain method, once
            continue
        _wrapped.append((cls, name, method if name in cls.__dict__ else None))
        setattr(cls, name, _explaining(method))
    return True


def call_overhead_ns(calls: int = 200_000) -> float:
    """What the wrapping adds to one callback, in ns: a trivial do_step called wrapped and unwrapped (best of 5)."""
    class Slave:
        def do_step(self, t, dt):
            return True

    plain, wrapped = Slave.do_step, _explaining(Slave.do_step)
    s = Slave()
    best = {}
    for fn in (plain, wrapped) * 5:
        t0 = time.perf_counter_ns()
        for _ in range(calls):
            fn(s, 0.0, 0.001)
        best[fn] = min(best.get(fn, float("inf")), (time.perf_counter_ns() - t0) / calls)
    return best[wrapped] - best[plain]


def set_active(active: bool) -> None:
    """Wrap the callbacks of the FMUs instantiated from now on (the default), or not and unwrap every class
    wrapped so far (a benchmark measures what the wrapping costs)."""
    global _active
    _active = active
    if not active:
        while _wrapped:
            cls, name, method = _wrapped.pop()
            if method is None:  # it was inherited
                delattr(cls, name)
            else:
                setattr(cls, name, method)


def _explaining(method: Callable) -> Callable:
    """`method` wrapped so that an exception leaves its explanation; with the method's own parameters where they
    are plain ones (a call with *args and **kwargs costs several times as much), else with *args, **kwargs."""
    params = list(inspect.signature(method).parameters.values())
    plain = params and all(p.kind is p.POSITIONAL_OR_KEYWORD and p.default is p.empty for p in params)
    names = ", ".join(p.name for p in params) if plain else "self, *args, **kwargs"
    self_name = params[0].name if plain else "self"
    source = (f"def call({names}):\n"
              f"    try:\n"
              f"        return method({names})\n"
              f"    except BaseException as exc:\n"
              f"        record({self_name}, exc)\n"
              f"        raise\n")
    env = {"method": method, "record": _record}
    exec(source, env)  # noqa: S102 (the method's own parameter names, identifiers)
    call = functools.wraps(method)(env["call"])
    setattr(call, _WRAPPED, True)
    return call


def _record(slave, exc: BaseException) -> None:
    _faults[getattr(slave, "instance_name", "")] = explain(exc)


def take(instance_name: str) -> str | None:
    """The explanation of the last exception of the instance of this name, or None."""
    return _faults.get(instance_name)


def forget(instance_name: str) -> None:
    """Drop what an earlier instance of that name left (a new instance starts clean)."""
    _faults.pop(instance_name, None)
