"""The guard against a run too big to be meant: refused before it starts unless forced.

`step = 1e-9` once made 29 million steps in 10 minutes and a 1.07 GB result.csv before anyone
noticed. A run that would make more than MAX_STEPS communication steps, or write more than
MAX_CSV_BYTES of result.csv, is bad input: one line with the projected steps and size and how to
go ahead anyway (`--force` on the command line, `force=True` from Python), before anything runs.

The projection is made from what is known before the first step: the communication steps from the
start and stop time and the step (counted as the master counts them), the rows of result.csv from
the steps and `record_every` (the start, every record_every-th point, and the stop time if it falls
between), and its bytes from the rows, the recorded columns (known once the master has checked the
FMUs: `Master.record`) and BYTES_PER_VALUE, the bytes the CSV writer takes per value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..engine.errors import ConfigError

MAX_STEPS = 10 ** 8  # communication steps of one run (about 30 min at the nominal system's 18 µs per step)
MAX_CSV_BYTES = 10 ** 9  # bytes of one run's result.csv (1 GB)
# Bytes per value of result.csv, its separator included, as CsvStream writes them ('%.17g'): measured on the
# nominal scenario's result.csv with the default controller (SACD, 200 s at 1 ms, every 10th point: 20001 rows
# of 31 columns, 610.6 bytes per row); the LQR system's (20 columns) has 379.9 bytes per row, 19.0 per value.
BYTES_PER_VALUE = 19.7
# step_times.csv (run --step-times: a row every step) writes its µs with three decimals: 43.3 bytes per row of its
# 7 columns on small-step with LQR (2 s at 1 ms), 6.2 per value.
BYTES_PER_STEP_TIME = 6.2
FORCE_HINT = "give --force to run it anyway (force=True in Python)"


def communication_steps(start_time: float, stop_time: float, step: float) -> int:
    """The communication steps from start_time to stop_time, as `Master.run` makes them: whole steps, and one
    shorter last step when the stop time is no multiple of the step after the start. A step too small for the
    count to be a number at all (span / step overflows) is refused: no run could make it."""
    span = stop_time - start_time
    ratio = span / step
    if not math.isfinite(ratio):
        raise ConfigError(f"a step of {step:g} s over {span:g} s makes more communication steps than can be "
                          "counted")
    steps = int(math.floor(ratio + 1e-9))
    if span - steps * step > 1e-9 * step:
        steps += 1
    return steps


def recorded_rows(steps: int, record_every: int) -> int:
    """Rows of result.csv for a run of `steps` steps that records every `record_every`-th communication point:
    the start, every record_every-th point, and the stop time when the last step is not one of them."""
    return 1 + steps // record_every + (1 if steps % record_every else 0)


def csv_bytes(rows: int, columns: int) -> int:
    """The projected size of a result.csv of `rows` rows of `columns` recorded columns and the time column."""
    return round(rows * (columns + 1) * BYTES_PER_VALUE)


def step_times_bytes(steps: int, columns: int) -> int:
    """The projected size of a step_times.csv of a row per step with `columns` columns and the time column."""
    return round(steps * (columns + 1) * BYTES_PER_STEP_TIME) if columns else 0


def _amount(size: float) -> str:
    """Bytes in words, decimal units: '12.2 TB', '850 MB'."""
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if size >= scale:
            return f"{size / scale:.3g} {unit}"
    return f"{size:.0f} bytes"


def problem(steps: int, rows: int, columns: int, cause: str = "", what: str = "the run",
            detail: str = "", every: int = 0, times_columns: int = 0) -> str | None:
    """Why a run of this size is refused, in one line (None: it is not too big). rows: of result.csv (0: a run
    that writes none, as a campaign's or a margin trial's); cause: what sets the size (the options given, or the
    scenario file), the line's beginning; what: the run's name in it ('each campaign run'); detail: how the steps
    come about ('200 s in steps of 1e-09 s'); every: the steps per recorded row, if known; times_columns: the
    columns of step_times.csv, for a run that writes one (its bytes count with result.csv's)."""
    size = (csv_bytes(rows, columns) if rows else 0) + step_times_bytes(steps, times_columns)
    over_steps, over_size = steps > MAX_STEPS, size > MAX_CSV_BYTES
    if not (over_steps or over_size):
        return None
    notes = [n for n in (detail, f"more than {MAX_STEPS:,}" if over_steps else "") if n]
    line = (f"{cause}: " if cause else "") + f"{what} would make {steps:,} communication steps" \
        + (f" ({'; '.join(notes)})" if notes else "")
    if rows:
        line += (f" and write about {_amount(size)} of result.csv ({rows:,} rows of {columns + 1} columns"
                 + (f", one every {every} steps" if every > 1 else ", one every step" if every == 1 else "")
                 + (")" if times_columns or not over_size else f"; more than {_amount(MAX_CSV_BYTES)})"))
    if times_columns:
        line += (f" and about {_amount(step_times_bytes(steps, times_columns))} of step_times.csv ({steps:,} rows of "
                 f"{times_columns + 1} columns)" + (f"; together more than {_amount(MAX_CSV_BYTES)}" if over_size
                                                     else ""))
    return f"{line}; {FORCE_HINT}"


def check(steps: int, rows: int, columns: int, force: bool = False, *, cause: str = "", what: str = "the run",
          detail: str = "", every: int = 0, times_columns: int = 0) -> None:
    """Refuse (ConfigError, one line) a run of more than MAX_STEPS steps or a result.csv of more than
    MAX_CSV_BYTES, unless `force`. Arguments as `problem`'s."""
    if force:
        return
    line = problem(steps, rows, columns, cause, what, detail, every, times_columns)
    if line is not None:
        raise ConfigError(line)


@dataclass(frozen=True)
class Projection:
    """What a run will make, from its scenario before it starts."""

    steps: int  # communication steps
    rows: int  # rows of result.csv (0: the run writes none)
    columns: int  # recorded columns, the time column not counted
    cause: str = ""  # what sets the size, for the refusal's line: the options given, or the scenario file
    what: str = "the run"
    detail: str = ""  # how the steps come about: '200 s in steps of 1e-09 s'
    every: int = 0  # steps per recorded row (0: not said)
    times_columns: int = 0  # columns of step_times.csv (0: the run writes none)

    @property
    def csv_bytes(self) -> int:
        """The projected bytes of result.csv (0 for a run that writes none)."""
        return csv_bytes(self.rows, self.columns) if self.rows else 0

    @property
    def step_times_bytes(self) -> int:
        """The projected bytes of step_times.csv (0 for a run that writes none)."""
        return step_times_bytes(self.steps, self.times_columns)

    def check(self, force: bool = False) -> None:
        """Refuse the run (ConfigError, one line) if it is too big, unless `force` (see `check`)."""
        check(self.steps, self.rows, self.columns, force, cause=self.cause, what=self.what, detail=self.detail,
              every=self.every, times_columns=self.times_columns)


def project(scenario, columns: int, step: float | None = None, stop_time: float | None = None,
            record_every: int | None = None, *, source: str | None = None, csv: bool = True,
            what: str = "the run", start_time: float | None = None, times_columns: int = 0) -> Projection:
    """The projection of a run of a loaded scenario (cosim.config.scenario.Scenario) recording `columns` columns
    (`len(Master.record)`). step, stop_time, record_every: values given on the command line (None: not given),
    which win over the scenario's (a scenario from `prepare` carries them already) and are named in the refusal
    by their options (`--step 1e-09`); when none was given, `source` is (the scenario file; None: nothing).
    csv: whether the run writes result.csv (a campaign run or a margin trial does not: only its steps count);
    start_time: one given in place of the scenario's (the Python API's), named too; times_columns: those of the
    run's step_times.csv, if it writes one."""
    step_ = scenario.step if step is None else step
    stop = scenario.stop_time if stop_time is None else stop_time
    every = scenario.record_every if record_every is None else record_every
    given = [f"{flag} {value:g}" for flag, value in (("--start-time", start_time), ("--step", step),
                                                     ("--stop-time", stop_time), ("--record-every", record_every))
             if value is not None]
    cause = ", ".join(given) if given else (source or "")
    try:
        steps = communication_steps(scenario.start_time, stop, step_)
    except ConfigError as exc:
        raise ConfigError(f"{cause}: {exc}" if cause else str(exc)) from None
    detail = f"{stop - scenario.start_time:g} s in steps of {step_:g} s"
    return Projection(steps, recorded_rows(steps, every) if csv else 0, columns, cause, what, detail, every,
                      times_columns)


def check_scenario(scenario, master, force: bool = False, step: float | None = None,
                   stop_time: float | None = None, record_every: int | None = None, *, source: str | None = None,
                   csv: bool = True, what: str = "the run", start_time: float | None = None,
                   step_times: bool = False, paced: bool = False) -> Projection:
    """The guard of a prepared run (`cosim.jobs.run.prepare`'s scenario and Master): its projection, or
    ConfigError (one line) if it is too big and not `force`d. step_times: the run writes step_times.csv (two
    columns per FMU, three more when paced). Other arguments as `project`'s."""
    times_columns = (2 * len(master.fmus) + (3 if paced else 0)) if step_times else 0
    projection = project(scenario, len(master.record), step, stop_time, record_every, source=source, csv=csv,
                         what=what, start_time=start_time, times_columns=times_columns)
    projection.check(force)
    return projection
