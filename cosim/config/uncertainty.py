"""Uncertainty specifications (TOML) and the parameter sets drawn from them.

    per_run_seed = "plant.noise_seed"      # optional: a parameter set to a fresh integer per run

    [parameter."plant.C*"]                 # FMU.pattern: every matching parameter, one draw each
    relative = 0.10                        # uniform within +-10 % of the FMU's start value
    [parameter."plant.m"]
    relative = 0.05
    [parameter."plant.tau_delta_e"]
    uniform = [0.0, 0.02]                  # or normal = [mean, std], or choice = [a, b, ...]
    [scheme]
    choice = ["gauss-seidel", "jacobi"]

Draws are deterministic: run i of a campaign with seed S uses its own generator
seeded with (S, i), so adding runs never changes the earlier ones.
"""

from __future__ import annotations

import fnmatch
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..engine.master import SCHEMES, ConfigError

KINDS = ("relative", "uniform", "normal", "choice")


@dataclass
class Distribution:
    kind: str
    args: tuple

    def draw(self, rng: np.random.Generator, nominal: float | None):
        if self.kind == "relative":
            return float(nominal * (1.0 + rng.uniform(-self.args[0], self.args[0])))
        if self.kind == "uniform":
            return float(rng.uniform(*self.args))
        if self.kind == "normal":
            return float(rng.normal(*self.args))
        return self.args[int(rng.integers(len(self.args)))]


@dataclass
class Uncertainty:
    path: Path
    parameters: dict[str, Distribution]  # pattern "fmu.glob" -> distribution
    scheme: Distribution | None
    per_run_seed: str | None

    def expand(self, variables: dict[str, dict]) -> dict[str, tuple[Distribution, float | None]]:
        """Every concrete 'fmu.var' the patterns match, with its nominal (start) value.

        variables: {fmu: {name: FMPy ScalarVariable}} of the settable parameters. Every value a
        distribution can give must fit the variable's type, and per_run_seed must name an
        Integer parameter.
        """
        out: dict[str, tuple[Distribution, float | None]] = {}
        for pattern, dist in self.parameters.items():
            fmu, _, var_pattern = pattern.partition(".")
            where = f"{self.path}: parameter.\"{pattern}\""
            if fmu not in variables:
                raise ConfigError(f"{where}: the system has no FMU '{fmu}' ({', '.join(variables)})")
            names = sorted(n for n in variables[fmu] if fnmatch.fnmatchcase(n, var_pattern))
            if not names:
                raise ConfigError(f"{where} matches no parameter of '{fmu}'")
            for n in names:
                v = variables[fmu][n]
                _check_type(dist, v.type, f"{where}: '{fmu}.{n}'")
                nominal = float(v.start) if v.type == "Real" and v.start is not None else None
                if dist.kind == "relative" and nominal is None:
                    raise ConfigError(f"{where}: '{fmu}.{n}' has no start value to vary relative to")
                out[f"{fmu}.{n}"] = (dist, nominal)
        if self.per_run_seed:
            fmu, _, name = self.per_run_seed.partition(".")
            v = variables.get(fmu, {}).get(name)
            if v is None:
                raise ConfigError(f"{self.path}: per_run_seed = '{self.per_run_seed}' names no parameter of the "
                                  f"system (FMUs: {', '.join(variables)})")
            if v.type != "Integer":
                raise ConfigError(f"{self.path}: per_run_seed = '{self.per_run_seed}' is a {v.type} parameter; "
                                  "a seed must be an Integer")
        return out

    def draw(self, seed: int, index: int, expanded) -> tuple[dict[str, dict], str | None]:
        """Run `index`'s parameter overrides {fmu: {var: value}} and scheme (None: the scenario's)."""
        rng = np.random.default_rng([seed, index])
        overrides: dict[str, dict] = {}
        for ref, (dist, nominal) in expanded.items():
            fmu, _, var = ref.partition(".")
            overrides.setdefault(fmu, {})[var] = dist.draw(rng, nominal)
        if self.per_run_seed:
            fmu, _, var = self.per_run_seed.partition(".")
            overrides.setdefault(fmu, {})[var] = int(np.random.default_rng([seed, index, 1]).integers(0, 2**31))
        scheme = self.scheme.draw(rng, None) if self.scheme else None
        return overrides, scheme


def _check_type(dist: Distribution, fmi_type: str, where: str) -> None:
    """Every value the distribution can give is of the FMI type."""
    def number(x) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    if dist.kind != "choice":
        if fmi_type != "Real":
            raise ConfigError(f"{where} is {fmi_type}; {dist.kind} draws real numbers (use choice = [...])")
        return
    fits = {"Real": lambda x: number(x) and math.isfinite(x), "Integer": lambda x: isinstance(x, int) and not isinstance(x, bool),
            "Boolean": lambda x: isinstance(x, bool), "String": lambda x: isinstance(x, str)}.get(fmi_type)
    bad = [x for x in dist.args if fits is None or not fits(x)]
    if bad:
        raise ConfigError(f"{where} is {fmi_type}; choice holds {bad[0]!r}, which is not")


def _distribution(table: dict, where: str) -> Distribution:
    kinds = [k for k in KINDS if k in table]
    extra = sorted(set(table) - set(KINDS))
    if extra:
        raise ConfigError(f"{where}: unknown key '{extra[0]}' (use one of {', '.join(KINDS)})")
    if len(kinds) != 1:
        raise ConfigError(f"{where}: give exactly one of {', '.join(KINDS)}")
    kind, value = kinds[0], table[kinds[0]]

    def number(v) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    if kind == "relative":
        if not (number(value) and 0 <= value < 1):
            raise ConfigError(f"{where}: relative must be a number in [0, 1), got {value!r}")
        return Distribution(kind, (float(value),))
    if kind in ("uniform", "normal"):
        if not (isinstance(value, list) and len(value) == 2 and all(number(v) for v in value)):
            raise ConfigError(f"{where}: {kind} must be a pair of numbers, got {value!r}")
        if kind == "uniform" and not value[0] <= value[1]:
            raise ConfigError(f"{where}: uniform needs low <= high, got {value!r}")
        if kind == "normal" and not value[1] >= 0:
            raise ConfigError(f"{where}: normal needs a standard deviation >= 0, got {value[1]!r}")
        return Distribution(kind, (float(value[0]), float(value[1])))
    if not (isinstance(value, list) and value):
        raise ConfigError(f"{where}: choice must be a non-empty list, got {value!r}")
    return Distribution(kind, tuple(value))


def load_uncertainty(path: Path | str) -> Uncertainty:
    """Read and check an uncertainty file; errors name the file and the entry."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a directory, not an uncertainty file")
    if not path.is_file():
        raise ConfigError(f"{path}: uncertainty file not found")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    unknown = sorted(set(data) - {"parameter", "scheme", "per_run_seed", "description"})
    if unknown:
        raise ConfigError(f"{path}: '{unknown[0]}' is not a known key (parameter, scheme, per_run_seed)")
    params = {}
    table = data.get("parameter", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: 'parameter' must be a table of [parameter.\"fmu.name\"] entries")
    for pattern, spec in table.items():
        where = f"{path}: parameter.\"{pattern}\""
        if "." not in pattern or not isinstance(spec, dict):
            raise ConfigError(f"{where}: expected [parameter.\"fmu.name\"] with a distribution")
        params[pattern] = _distribution(spec, where)
    scheme = None
    if "scheme" in data:
        if not isinstance(data["scheme"], dict):
            raise ConfigError(f"{path}: 'scheme' must be a table with choice = [...]")
        scheme = _distribution(data["scheme"], f"{path}: scheme")
        if scheme.kind != "choice" or not all(s in SCHEMES for s in scheme.args):
            raise ConfigError(f"{path}: scheme must be choice = [...] of {', '.join(SCHEMES)}")
    seed_param = data.get("per_run_seed")
    if seed_param is not None and not (isinstance(seed_param, str) and "." in seed_param):
        raise ConfigError(f"{path}: per_run_seed must be 'fmu.parameter', got {seed_param!r}")
    return Uncertainty(path, params, scheme, seed_param)
