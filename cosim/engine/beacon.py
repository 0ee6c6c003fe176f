"""Where a run is, in memory another process can read: the FMU and FMI call in progress, and the time.

The master writes into a `Beacon` before every FMI call it makes: one 8-byte store
into shared memory, no system call. If its process dies (a signal, `exit()` inside
an FMU, the OOM killer, a time or memory limit), the supervising process reads the
beacon and can say which FMU was in which call at which communication point
(cosim/engine/supervisor.py).

The master also records its rows into the beacon (`block`): the rows it has not yet
handed to its sinks (result.csv) are in shared memory too, so a supervisor keeps every
row recorded before the process died, not only those flushed.

Layout (native byte order, 8-byte slots, then a table, then the block of rows):
  slot 0  magic
  slot 1  code of the call in progress (int64): 0 the master's own work, else 1 + the
          index of an (FMU, call) pair in the table
  slot 2  t (float64): the communication point the step in progress started from, which
          every FMU had completed; the start time during initialization
  slot 3  phase (int64): PHASES
  slot 4  the length of the table in bytes
  slot 5  rows in the block; slot 6 its width (columns); slot 7 its size (rows)
  slot 8  rows at the start of the block already handed on (a paced run hands rows on a few at a time)
  from byte 128: the table, JSON [[fmu, call], ...], written once per session
  from byte BLOCK_AT: the block's times (size float64), then its values (size x width float64)
"""

from __future__ import annotations

import json
import math
import mmap
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .recording import BLOCK_ROWS

MAGIC = 0x6866762D62636E31  # "hfv-bcn1"
BEACON_FILE = "beacon"  # its name in a supervision folder
TABLE_AT = 128
BLOCK_AT = 1 << 16
SIZE = 1 << 20  # at least: a block of BLOCK_ROWS rows of up to 239 columns
CALL, TIME, PHASE, TABLE_LEN, ROWS, WIDTH, BLOCK_SIZE, HANDED = 1, 2, 3, 4, 5, 6, 7, 8
PHASES = ("not started", "initializing", "stepping", "ending", "delivered")
STARTING, INITIALIZING, STEPPING, ENDING, DELIVERED = range(5)


@dataclass(frozen=True)
class Reading:
    """What a beacon said when it was read."""

    fmu: str | None  # None: no FMI call was in progress (the master's own work)
    call: str | None
    time: float  # see the module doc, slot 2
    phase: str

    @property
    def delivered(self) -> bool:
        return self.phase == PHASES[DELIVERED]

    def where(self) -> str:
        """'controller in fmi2DoStep from t = 0.2 s', or what the run was doing when no call was in progress."""
        t = f"t = {self.time:.6g} s"
        if self.phase == PHASES[STARTING]:
            return "before the FMUs were loaded"
        if self.fmu is None:
            return {"initializing": "in the master, before the first step",
                    "stepping": f"in the master, at {t}",
                    "ending": f"in the master, after the last step ({t})"}.get(self.phase, "in the master")
        what = f"{self.fmu} in {self.call}"
        if self.phase == PHASES[INITIALIZING]:
            return f"{what}, before the first step"
        if self.phase == PHASES[ENDING]:
            return f"{what}, after the last step ({t})"
        return f"{what} from {t}"

    def last_point(self) -> float | None:
        """The last communication point every FMU completed, or None before the first step."""
        if self.phase in (PHASES[STEPPING], PHASES[ENDING], PHASES[DELIVERED]) and math.isfinite(self.time):
            return self.time
        return None


class Beacon:
    """A small shared record of the master's position (see the module doc)."""

    def __init__(self, buffer: mmap.mmap | bytearray, path: Path | None = None):
        self.buffer = buffer
        self.path = path
        view = memoryview(buffer)
        self.slots = view[:TABLE_AT].cast("q")  # int64 slots
        self.reals = view[:TABLE_AT].cast("d")  # the same slots as float64
        self._table: list[tuple[str, str]] | None = None

    @staticmethod
    def size_for(columns: int) -> int:
        """Bytes of a beacon whose block holds BLOCK_ROWS rows of `columns` recorded columns."""
        need = BLOCK_AT + 8 * BLOCK_ROWS * (columns + 1)
        return max(SIZE, -(-need // mmap.PAGESIZE) * mmap.PAGESIZE)

    @classmethod
    def private(cls) -> "Beacon":
        """A beacon only this process sees (a run nobody supervises writes into it all the same)."""
        return cls(bytearray(SIZE))._reset()

    @classmethod
    def shared(cls, columns: int = 0) -> "Beacon":
        """Anonymous shared memory: a child forked after this sees the same bytes."""
        return cls(mmap.mmap(-1, cls.size_for(columns)))._reset()

    @classmethod
    def create(cls, path: Path | str, columns: int = 0) -> "Beacon":
        """A file-backed beacon for a child started as a new program (it opens the same path)."""
        path = Path(path)
        with open(path, "wb") as f:
            f.truncate(cls.size_for(columns))
        return cls.open(path)._reset()

    @classmethod
    def open(cls, path: Path | str) -> "Beacon":
        path = Path(path)
        fd = os.open(path, os.O_RDWR)
        try:
            return cls(mmap.mmap(fd, os.fstat(fd).st_size), path)
        finally:
            os.close(fd)

    def _reset(self) -> "Beacon":
        self.slots[0] = MAGIC
        self.slots[CALL], self.slots[PHASE], self.slots[TABLE_LEN] = 0, STARTING, 0
        self.slots[ROWS] = self.slots[WIDTH] = self.slots[BLOCK_SIZE] = self.slots[HANDED] = 0
        self.reals[TIME] = math.nan
        return self

    def declare(self, calls: list[tuple[str, str]]) -> None:
        """The (FMU, call) pairs the codes stand for: code 1 + i is calls[i]."""
        data = json.dumps(calls).encode()
        if TABLE_AT + len(data) > BLOCK_AT:  # so many FMUs that the table does not fit: name fewer calls
            data = json.dumps([(fmu, "an FMI call") for fmu, _ in calls]).encode()[:BLOCK_AT - TABLE_AT]
        self.buffer[TABLE_AT:TABLE_AT + len(data)] = data
        self.slots[TABLE_LEN] = len(data)
        self._table = list(calls)

    def block(self, size: int, width: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Arrays for the master's block of rows in the beacon: (times, values), or None if it does not fit."""
        if BLOCK_AT + 8 * size * (width + 1) > len(self.buffer):
            self.slots[BLOCK_SIZE] = 0
            return None
        self.slots[ROWS], self.slots[WIDTH], self.slots[BLOCK_SIZE], self.slots[HANDED] = 0, width, size, 0
        times = np.frombuffer(self.buffer, np.float64, count=size, offset=BLOCK_AT)
        values = np.frombuffer(self.buffer, np.float64, count=size * width, offset=BLOCK_AT + 8 * size)
        return times, values.reshape(size, width)

    def pending_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the rows recorded but not yet handed to the sinks (none if the block was elsewhere)."""
        size, width, n = self.slots[BLOCK_SIZE], self.slots[WIDTH], self.slots[ROWS]
        first = self.slots[HANDED]
        if not (size > 0 and 0 <= first <= n <= size and width >= 0):
            return np.zeros(0), np.zeros((0, max(width, 0)))
        times = np.frombuffer(self.buffer, np.float64, count=n, offset=BLOCK_AT)[first:].copy()
        values = np.frombuffer(self.buffer, np.float64, count=size * width, offset=BLOCK_AT + 8 * size)
        return times, values.reshape(size, width)[first:n].copy()

    def phase(self, phase: int, t: float | None = None) -> None:
        self.slots[CALL] = 0
        if t is not None:
            self.reals[TIME] = t
        self.slots[PHASE] = phase

    def read(self) -> Reading:
        """The beacon as it is now."""
        if self.slots[0] != MAGIC:
            return Reading(None, None, math.nan, PHASES[STARTING])
        code, phase = self.slots[CALL], self.slots[PHASE]
        fmu, call = self.call_of(code)
        return Reading(fmu, call, self.reals[TIME], PHASES[phase] if 0 <= phase < len(PHASES) else "unknown")

    def call_of(self, code: int) -> tuple[str | None, str | None]:
        """The (FMU, call) a code stands for; (None, None) for the master's own work."""
        table = self._table
        if table is None:
            n = self.slots[TABLE_LEN]
            try:
                table = [tuple(x) for x in json.loads(bytes(self.buffer[TABLE_AT:TABLE_AT + n]))] if n else []
            except ValueError:
                table = []
            if table:
                self._table = table  # written once per session: read once
        return table[code - 1] if 0 < code <= len(table) else (None, None)

    def close(self) -> None:
        self.slots.release()
        self.reals.release()
        if isinstance(self.buffer, mmap.mmap):
            try:
                self.buffer.close()
            except BufferError:  # arrays of a block still point into it: it goes with them
                pass
