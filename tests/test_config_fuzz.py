"""Scenario, system and uncertainty files with random keys, types and values: exit 0, 1 or 2, never a traceback.

Each example takes a bundled file, changes it at random (a value replaced by one of
another type or out of range, a key added or removed, at any depth), writes it back
as TOML and runs the real command on it in this process.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import tomllib
from pathlib import Path

from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from cosim.cli import main

from .conftest import ROOT

SCENARIOS = ROOT / "scenarios"
NAMES = ["system", "step", "stop_time", "start_time", "scheme", "record_every", "controller", "parameters",
         "bounds", "fmus", "connections", "order", "record", "figures", "panels", "file", "series", "parameter",
         "relative", "uniform", "choice", "normal", "per_run_seed", "plant", "m", "tracking", "signal", "x"]

scalars = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
                    st.floats(-1e3, 1e3), st.booleans(), st.text(max_size=12), st.sampled_from(NAMES),
                    st.sampled_from(["plant.V", "plant.m", "builtin:plant", "jacobi", "gauss-seidel", "../x.png"]))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                       st.dictionaries(st.sampled_from(NAMES), inner, max_size=3)),
                      max_leaves=6)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"


def to_toml(data: dict) -> str:
    return "".join(f"{json.dumps(k)} = {toml_value(v)}\n" for k, v in data.items())


@st.composite
def mutated(draw, name: str) -> dict:
    """A bundled TOML file with one to three random changes."""
    data = tomllib.loads((SCENARIOS / name).read_text())
    for _ in range(draw(st.integers(1, 3))):
        node = data
        for _ in range(draw(st.integers(0, 3))):  # walk down into a table or list
            children = list(node.items()) if isinstance(node, dict) else list(enumerate(node))
            children = [(k, c) for k, c in children if isinstance(c, (dict, list)) and c]
            if not children:
                break
            node = draw(st.sampled_from(children))[1]
        if isinstance(node, dict):
            action = draw(st.sampled_from(["replace", "add", "delete"]))
            keys = sorted(node)
            if action == "add" or not keys:
                node[draw(st.sampled_from(NAMES))] = draw(values)
            elif action == "replace":
                node[draw(st.sampled_from(keys))] = draw(values)
            else:
                del node[draw(st.sampled_from(keys))]
        elif node:
            node[draw(st.integers(0, len(node) - 1))] = draw(values)
    return data


def run_cli(args: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(args)
    return code, err.getvalue()


def check(code: int, err: str) -> None:
    event(f"exit {code}")
    assert code in (0, 1, 2), err
    assert "Traceback" not in err and "internal error" not in err, err
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("hfv-cosim: error: "), err


def short_enough(data: dict) -> bool:
    """Keep a run short: --stop-time 0.02 after a start far in the past would step for ever."""
    start = data.get("start_time", 0.0)
    return not (isinstance(start, (int, float)) and not isinstance(start, bool) and start < -1.0)


FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                      HealthCheck.too_slow])


def _run_args(scenario: Path, build_dir: Path, out: Path) -> list[str]:
    return ["run", "--scenario", str(scenario), "--controller", "lqr", "--step", "0.01", "--stop-time", "0.02",
            "--no-figures", "--out", str(out), "--build-dir", str(build_dir)]


@FUZZ
@given(data=mutated("nominal.toml"))
def test_random_scenario_files_exit_0_1_or_2(data, tmp_path, build_dir):
    assume(short_enough(data))
    d = tmp_path / "s"
    d.mkdir(exist_ok=True)
    (d / "hfv-system.toml").write_text((SCENARIOS / "hfv-system.toml").read_text())
    (d / "fuzzed.toml").write_text(to_toml(data))
    check(*run_cli(_run_args(d / "fuzzed.toml", build_dir, d / "out")))


@FUZZ
@given(data=mutated("hfv-system.toml"))
def test_random_system_files_exit_0_1_or_2(data, tmp_path, build_dir):
    d = tmp_path / "y"
    d.mkdir(exist_ok=True)
    (d / "hfv-system.toml").write_text(to_toml(data))
    (d / "fuzzed.toml").write_text((SCENARIOS / "nominal.toml").read_text())
    check(*run_cli(_run_args(d / "fuzzed.toml", build_dir, d / "out")))


@FUZZ
@given(data=mutated("uncertainty-default.toml"))
def test_random_uncertainty_files_exit_0_or_2(data, tmp_path, build_dir):
    path = tmp_path / "u.toml"
    path.write_text(to_toml(data))
    code, err = run_cli(["campaign", "--controller", "lqr", "--samples", "3", "--uncertainty", str(path),
                         "--dry-run", "--build-dir", str(build_dir)])
    check(code, err)
    assert code != 1, err
