"""The API's progress bar: tqdm's, as a widget in a notebook that has ipywidgets, as text elsewhere."""

from __future__ import annotations

import importlib.util
import sys
from typing import Callable

from tqdm.auto import tqdm as auto_tqdm
from tqdm.std import tqdm as std_tqdm


class text_tqdm(std_tqdm):
    monitor_interval = 0  # no monitor thread: a call leaves no thread behind


class notebook_tqdm(auto_tqdm):
    monitor_interval = 0


def _in_kernel() -> bool:
    """Whether this process is a Jupyter kernel (its stderr is ipykernel's stream, not a terminal)."""
    return "ipykernel" in sys.modules and type(sys.stderr).__module__.startswith("ipykernel")


def wanted(progress: bool | None) -> bool:
    """progress=None: a bar on a terminal or in a notebook, none in a log; True or False as said."""
    if progress is not None:
        return bool(progress)
    return _in_kernel() or (hasattr(sys.stderr, "isatty") and sys.stderr.isatty())


class Bar:
    """progress(done, total, note) drawn with tqdm; `close()` at the end. unit: what `done` counts."""

    def __init__(self, label: str, unit: str = "") -> None:
        self.label, self.unit = label, unit
        self._bar = None

    def _make(self, total: float):
        tqdm = _tqdm()
        fmt = "{l_bar}{bar}| {n:.4g}/{total:.4g}" + (f" {self.unit}" if self.unit else "") + " [{elapsed}<{remaining}]"
        return tqdm(total=total, desc=self.label, bar_format=fmt, leave=True, dynamic_ncols=True)

    def __call__(self, done: float, total: float, note: str = "") -> None:
        if self._bar is None:
            self._bar = self._make(total)
        if total != self._bar.total:
            self._bar.total = total
        self._bar.n = min(done, total)
        if note:
            self._bar.set_postfix_str(note, refresh=False)
        self._bar.refresh()

    def say(self, line: str) -> None:
        """A line of its own (a stall report), under the bar."""
        text = f"hfv-cosim: {self.label}: {line}"
        if self._bar is not None:
            self._bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _tqdm():
    """tqdm.auto where a notebook can draw its widget, else the text bar."""
    if _in_kernel() and importlib.util.find_spec("ipywidgets") is not None:  # tqdm.auto's widget needs it
        return notebook_tqdm
    return text_tqdm


def bar(progress: bool | None, label: str, unit: str = "") -> tuple[Callable | None, Callable[[str], None] | None,
                                                                     Callable[[], None]]:
    """(progress callback or None, note callback or None, close) for a call."""
    if not wanted(progress):
        return None, None, lambda: None
    b = Bar(label, unit)
    return b, b.say, b.close
