"""The fuzzy basis of the SACD laws: w(X)^T w(X) of a grid rule base with Gaussian memberships.

w_j(X) = prod_i mu_ij(X_i) / sum_j prod_i mu_ij(X_i) (eq. 8). On a grid rule base
(every combination of one membership function per input is a rule) both sums
factor over the inputs:

    w^T w = prod_i [ sum_k mu_ik(X_i)^2 / (sum_k mu_ik(X_i))^2 ]

so N = prod_i n_i rules cost sum_i n_i exponentials, not N products.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Axis:
    """n Gaussian membership functions evenly spaced over [low, high] for one input."""

    low: float
    high: float
    n: int
    width: float = 1.0  # standard deviation as a fraction of the spacing

    def __post_init__(self) -> None:
        if not (isinstance(self.n, int) and self.n >= 1):
            raise ValueError(f"fuzzy axis needs n >= 1 membership functions, got {self.n}")
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.high > self.low):
            raise ValueError(f"fuzzy axis needs low < high, got [{self.low}, {self.high}]")
        if not (math.isfinite(self.width) and self.width > 0):
            raise ValueError(f"fuzzy membership width must be positive, got {self.width}")

    def centres(self) -> list[float]:
        if self.n == 1:
            return [0.5 * (self.low + self.high)]
        step = (self.high - self.low) / (self.n - 1)
        return [self.low + k * step for k in range(self.n)]

    def sigma(self) -> float:
        span = self.high - self.low
        return self.width * (span / (self.n - 1) if self.n > 1 else span)


class GridRuleBase:
    """The rule base over the measured states; `wtw(values)` is w^T w in (0, 1].

    `wtw` is straight-line code generated for this grid (`_compile`), the same operations in the
    same order as `wtw_reference`, which says what it computes: a test holds the two to the bit.
    Unrolled, it costs a third of the loops (docs/controllers.md, "What the FMU frame costs").
    """

    def __init__(self, axes: list[Axis]):
        self.axes = list(axes)
        self._terms = [(tuple(a.centres()), 1.0 / (2.0 * a.sigma() ** 2)) for a in self.axes]
        finite = all(math.isfinite(v) for centres, k in self._terms for v in (*centres, k))
        # Constants go into the text by repr; a non-finite one (absurd axes) would not: keep the loop then.
        self.wtw = self._compile() if finite else self.wtw_reference

    @property
    def rules(self) -> int:
        return math.prod(a.n for a in self.axes)

    def wtw_reference(self, values) -> float:
        exp = math.exp
        result = 1.0
        for x, (centres, inv2s2) in zip(values, self._terms):
            d = [(x - c) * (x - c) for c in centres]
            # Memberships relative to the nearest centre's: the ratio is unchanged and never 0/0,
            # however far outside the envelope x lies.
            d0 = min(d)
            s1 = s2 = 0.0
            for di in d:
                m = exp((d0 - di) * inv2s2)
                s1 += m
                s2 += m * m
            result *= s2 / (s1 * s1)
        return result

    def _compile(self):
        """wtw_reference unrolled over this grid's axes and centres, constants inlined by repr (exact)."""
        lines = [f"def wtw(values):", f"    ({''.join(f'x{i}, ' for i in range(len(self._terms)))}) = values",
                 "    result = 1.0"]
        for i, (centres, inv2s2) in enumerate(self._terms):
            d = [f"d{i}_{j}" for j in range(len(centres))]
            m = [f"m{i}_{j}" for j in range(len(centres))]
            for dj, c in zip(d, centres):
                lines.append(f"    {dj} = (x{i} - {c!r}) * (x{i} - {c!r})")
            lines.append(f"    d0 = {d[0]}")
            for dj in d[1:]:  # min() as it runs: a later item replaces the least so far only if smaller
                lines.append(f"    d0 = {dj} if {dj} < d0 else d0")
            for dj, mj in zip(d, m):
                lines.append(f"    {mj} = exp((d0 - {dj}) * {inv2s2!r})")
            lines.append(f"    s1 = 0.0 + {' + '.join(m)}")
            lines.append(f"    s2 = 0.0 + {' + '.join(f'{mj} * {mj}' for mj in m)}")
            lines.append("    result *= s2 / (s1 * s1)")
        lines.append("    return result")
        env = {"exp": math.exp}
        exec("\n".join(lines), env)  # noqa: S102 (our own text: floats by repr, nothing from outside)
        return env["wtw"]
