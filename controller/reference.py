"""The reference generator: step commands through a second-order prefilter per channel.

    x_ref'' + 2 zeta_f omega_f x_ref' + omega_f^2 x_ref = omega_f^2 x_cmd

(docs/scenarios.md, "Reference generator"). The filter is advanced with its exact zero-order-hold
discretization, so the reference does not depend on the frame; a command step
inside a frame splits the frame at the step time. Plain Python floats: no FMI here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


def expm3(m: list[list[float]]) -> list[list[float]]:
    """Matrix exponential of a 3x3 matrix (scaling and squaring with a Taylor series)."""
    norm = max(sum(abs(v) for v in row) for row in m)
    s = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0 else 0
    a = [[v / 2.0**s for v in row] for row in m]
    result = [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]
    term = [row[:] for row in result]
    for k in range(1, 20):
        term = [[sum(term[i][n] * a[n][j] for n in range(3)) / k for j in range(3)] for i in range(3)]
        result = [[result[i][j] + term[i][j] for j in range(3)] for i in range(3)]
    for _ in range(s):
        result = [[sum(result[i][n] * result[n][j] for n in range(3)) for j in range(3)] for i in range(3)]
    return result


@dataclass
class Prefilter:
    """One channel: command schedule (time, value) steps from an initial value, and the filter state."""

    initial: float
    steps: list[tuple[float, float]] = field(default_factory=list)
    zeta: float = 0.95
    omega: float = 0.03

    def __post_init__(self) -> None:
        if not (math.isfinite(self.zeta) and self.zeta > 0):
            raise ValueError(f"prefilter damping zeta_f must be positive, got {self.zeta}")
        if not (math.isfinite(self.omega) and self.omega > 0):
            raise ValueError(f"prefilter bandwidth omega_f must be positive, got {self.omega}")
        if not math.isfinite(self.initial):
            raise ValueError(f"prefilter initial value must be finite, got {self.initial}")
        for t, v in self.steps:
            if not (math.isfinite(t) and math.isfinite(v)):
                raise ValueError(f"command step ({t}, {v}) is not finite")
        self.steps = sorted(self.steps)
        self.x = self.initial
        self.dx = 0.0
        self._discrete: dict[float, tuple[float, float, float, float, float, float]] = {}

    def command(self, t: float) -> float:
        """The command in force at time t (a step at t is already in force)."""
        value = self.initial
        for ts, v in self.steps:
            if ts <= t:
                value = v
            else:
                break
        return value

    def _zoh(self, dt: float) -> tuple[float, float, float, float, float, float]:
        cached = self._discrete.get(dt)
        if cached is None:
            w2, c = self.omega**2, 2.0 * self.zeta * self.omega
            e = expm3([[0.0, dt, 0.0], [-w2 * dt, -c * dt, w2 * dt], [0.0, 0.0, 0.0]])
            cached = (e[0][0], e[0][1], e[0][2], e[1][0], e[1][1], e[1][2])
            if len(self._discrete) < 64:
                self._discrete[dt] = cached
        return cached

    def advance(self, t: float, dt: float) -> None:
        """Advance the filter state from t to t + dt, the command held between its step times.

        The segment that ends the step takes what is left of dt (all of it without a command step), not
        the difference of two times, so that the step advances dt whatever the rounding of t (as the
        native FMU's instance.c cuts a step)."""
        end, done = t + dt, 0.0
        while t < end:
            nxt = min([ts for ts, _ in self.steps if t < ts < end] or [end])
            length = nxt - t if nxt < end else dt - done
            if not length > 0:  # a step a rounding away from the end: nothing left to advance (as instance.c)
                t = nxt
                continue
            cmd = self.command(t)
            a00, a01, b0, a10, a11, b1 = self._zoh(length)
            self.x, self.dx = a00 * self.x + a01 * self.dx + b0 * cmd, a10 * self.x + a11 * self.dx + b1 * cmd
            done += length
            t = nxt

    def outputs(self, t: float) -> tuple[float, float, float]:
        """(x_ref, x_ref', x_ref'') at time t from the present state."""
        ddx = self.omega**2 * (self.command(t) - self.x) - 2.0 * self.zeta * self.omega * self.dx
        return self.x, self.dx, ddx

    def state(self) -> list[float]:
        return [self.x, self.dx]

    def set_state(self, state: list[float]) -> None:
        self.x, self.dx = float(state[0]), float(state[1])


CHANNELS = ("V", "h")
STEP_SLOTS = 4
NEVER = 1e9  # a step time that no run reaches: the slot is unused
OUTPUTS = tuple(f"{ch}_ref{suffix}" for ch in CHANNELS for suffix in ("", "_dot", "_ddot"))
OUTPUT_DOCS = {f"{ch}_ref{suffix}": f"{ch} {what}" for ch in CHANNELS
               for suffix, what in (("", "reference"), ("_dot", "its rate"), ("_ddot", "its acceleration"))}


def parameter_fields() -> list[tuple]:
    """(name, type, default, description) of every parameter of the reference generator."""
    rows = [("zeta_f", float, 0.95, "prefilter damping ratio"),
            ("omega_f", float, 0.03, "prefilter natural frequency [rad/s]")]
    for ch, initial in zip(CHANNELS, (7700.0, 85000.0)):
        rows.append((f"{ch}_init", float, initial, f"initial {ch} command and reference"))
        for k in range(1, STEP_SLOTS + 1):
            rows.append((f"{ch}_step{k}_time", float, NEVER, f"time of {ch} command step {k} [s] ({NEVER:g}: unused)"))
            rows.append((f"{ch}_step{k}_value", float, 0.0, f"{ch} command from step {k} on"))
    return rows


class ReferenceLaw:
    """Both channels' prefilters: `step(t, dt)` advances them and gives OUTPUTS at t + dt."""

    def __init__(self, values: dict[str, float]):
        self.filters = {}
        for ch in CHANNELS:
            steps = [(values[f"{ch}_step{k}_time"], values[f"{ch}_step{k}_value"]) for k in range(1, STEP_SLOTS + 1)]
            try:
                self.filters[ch] = Prefilter(values[f"{ch}_init"], [(t, v) for t, v in steps if t < NEVER],
                                             values["zeta_f"], values["omega_f"])
            except ValueError as exc:
                raise ValueError(f"channel {ch}: {exc}") from None

    def outputs(self, t: float) -> tuple[float, ...]:
        return tuple(x for ch in CHANNELS for x in self.filters[ch].outputs(t))

    def step(self, t: float, dt: float) -> tuple[float, ...]:
        for f in self.filters.values():
            f.advance(t, dt)
        return self.outputs(t + dt)

    def state(self) -> list[float]:
        return [x for ch in CHANNELS for x in self.filters[ch].state()]

    def set_state(self, state: list[float]) -> None:
        for i, ch in enumerate(CHANNELS):
            self.filters[ch].set_state(state[2 * i:2 * i + 2])
