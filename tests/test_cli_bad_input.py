"""Bad input of every class: exit 2 in seconds, one line naming what is at fault, nothing simulated.

Each case is a real `hfv-cosim` process in a fresh directory with a copy of the scenarios.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from .cli_cases import run_each_in_a_folder
from .conftest import ROOT, assert_no_fatal_output

SYSTEM = (ROOT / "scenarios" / "hfv-system.toml").read_text()
NOMINAL = (ROOT / "scenarios" / "nominal.toml").read_text()
UNCERTAINTY = (ROOT / "scenarios" / "uncertainty-default.toml").read_text()


def _system_with(d: Path, extra: str) -> str:
    (d / "scenarios" / "bad-system.toml").write_text(SYSTEM + "\n" + extra)
    (d / "scenarios" / "bad.toml").write_text(NOMINAL.replace('"hfv-system.toml"', '"bad-system.toml"'))
    return "scenarios/bad.toml"


def _system_edited(d: Path, old: str, new: str) -> str:
    assert old in SYSTEM
    (d / "scenarios" / "bad-system.toml").write_text(SYSTEM.replace(old, new))
    (d / "scenarios" / "bad.toml").write_text(NOMINAL.replace('"hfv-system.toml"', '"bad-system.toml"'))
    return "scenarios/bad.toml"


def _described(d: Path, fmu: Path, old: str, new: str) -> str:
    """A copy of the FMU whose modelDescription.xml has `old` replaced by `new`."""
    out = d / f"Edited{fmu.name}"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.namelist():
            data = src.read(item)
            if item == "modelDescription.xml":
                assert old.encode() in data
                data = data.replace(old.encode(), new.encode())
            dst.writestr(item, data)
    return str(out)


def _model_exchange_only(d: Path, fmu: Path) -> str:
    """A copy of a built (ME and CS) FMU whose modelDescription.xml has no <CoSimulation> element."""
    out = d / f"ModelExchange{fmu.name}"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.namelist():
            data = src.read(item)
            if item == "modelDescription.xml":
                text = data.decode()
                text = re.sub(r"<CoSimulation\b.*?</CoSimulation>" if "</CoSimulation>" in text
                              else r"<CoSimulation\b[^>]*/>", "", text, flags=re.S)
                assert "<CoSimulation" not in text and "<ModelExchange" in text
                data = text.encode()
            dst.writestr(item, data)
    return str(out)


class Violation(str):
    """What check-controller must list among the violations on stdout (exit 1, nothing on stderr)."""


def _figure(panels: str, more: str = "") -> str:
    return f'[[figures]]\nfile = "extra.png"\n{more}panels = [{panels}]\n'


def _absolute_member_fmu(d: Path, lqr: Path) -> str:
    bad = d / "Evil.fmu"
    with zipfile.ZipFile(lqr) as src, zipfile.ZipFile(bad, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, src.read(item))
        dst.writestr("/tmp/hfv-evil.txt", "outside")
    return str(bad)


# (case id, setup(d, build_dir) -> list of args, what the one line must say)
CASES = [
    ("out-is-a-file", lambda d, b: (d / "taken").write_text("x") and
     ["run", "--controller", "lqr", "--out", "taken"], "--out taken: is a file, not a directory"),
    ("out-under-a-file", lambda d, b: (d / "plain").write_text("x") and
     ["run", "--controller", "lqr", "--out", "plain/sub"], "--out plain/sub: plain is a file, not a directory"),
    ("campaign-out-is-a-file", lambda d, b: (d / "taken").write_text("x") and
     ["campaign", "--controller", "lqr", "--samples", "2", "--out", "taken"],
     "--out taken: is a file, not a directory"),
    ("junit-not-writable", lambda d, b: (d / "f").write_text("x") and
     ["gate", "--controller", "lqr", "--max-h-err", "3", "--junit", "f/report.xml"], "f: is a file, not a directory"),
    ("figure-unknown-key", lambda d, b: ["run", "--controller", "lqr", "--scenario", _system_with(
        d, _figure('{ series = ["plant.V"] }', 'colour = "red"\n'))], "figures[6]: 'colour' is not a known key"),
    ("figure-outside-out", lambda d, b: ["run", "--controller", "lqr", "--scenario", _system_with(
        d, _figure('{ series = ["plant.V"] }').replace("extra.png", "../../escape.png"))],
     "must stay inside the output directory"),
    ("figure-bad-pair", lambda d, b: ["run", "--controller", "lqr", "--scenario", _system_with(
        d, _figure('{ error = ["plant.V"] }'))], "'error' must be a pair"),
    ("figure-bad-scale", lambda d, b: ["run", "--controller", "lqr", "--scenario", _system_with(
        d, _figure('{ series = ["plant.V"], scale = "big" }'))], "'scale' must be a finite number"),
    ("figure-not-recorded", lambda d, b: ["run", "--controller", "lqr", "--scenario", _system_with(
        d, _figure('{ series = ["plant.qbar"] }'))], "figures[6] (extra.png): plant.qbar is not recorded"),
    ("gate-untracked-signal", lambda d, b: ["gate", "--controller", "lqr", "--max-err", "gamma=1"],
     "--max-err gamma: the scenario tracks no signal 'gamma'"),
    ("compare-step-nan", lambda d, b: ["compare", "--step", "nan"], "argument --step: nan is not a finite number"),
    ("compare-timeout-negative", lambda d, b: ["compare", "--timeout", "-1"], "argument --timeout: must be > 0"),
    ("campaign-stop-negative", lambda d, b: ["campaign", "--samples", "2", "--stop-time", "-1"],
     "argument --stop-time: must be > 0"),
    ("export-ssp-step-inf", lambda d, b: ["export-ssp", "--step", "inf", "--out", "x.ssp"],
     "argument --step: inf is not a finite number"),
    ("record-every-zero", lambda d, b: ["run", "--record-every", "0"], "argument --record-every: must be >= 1"),
    ("uncertainty-strings-for-a-real", lambda d, b: (d / "u.toml").write_text(
        '[parameter."plant.m"]\nchoice = ["light", "heavy"]\n') and
     ["campaign", "--controller", "lqr", "--samples", "2", "--uncertainty", "u.toml"],
     "'plant.m' is Real; choice holds 'light'"),
    ("uncertainty-seed-names-nothing", lambda d, b: (d / "u.toml").write_text('per_run_seed = "plant.nothing"\n') and
     ["campaign", "--controller", "lqr", "--samples", "2", "--uncertainty", "u.toml"],
     "per_run_seed = 'plant.nothing' names no parameter"),
    ("uncertainty-seed-is-real", lambda d, b: (d / "u.toml").write_text('per_run_seed = "plant.m"\n') and
     ["campaign", "--controller", "lqr", "--samples", "2", "--uncertainty", "u.toml"],
     "is a Real parameter; a seed must be an Integer"),
    ("fmu-member-outside", lambda d, b: ["run", "--controller", _absolute_member_fmu(d, b / "LqrController.fmu")],
     "would be unpacked outside the FMU's folder"),
    ("trim-not-a-zip", lambda d, b: (d / "notzip.fmu").write_text("hello") and
     ["trim", "--fmu", "notzip.fmu"], "notzip.fmu: not an FMU (not a zip archive)"),
    ("scenario-parameter", lambda d, b: (d / "scenarios" / "p.toml").write_text(
        NOMINAL.replace("[parameters.plant]", "[parameters.plant]\nno_such = 1.0")) and
     ["run", "--controller", "lqr", "--scenario", "scenarios/p.toml"],
     "scenarios/p.toml [parameters.plant]: parameters of 'plant'"),
    ("set-parameter", lambda d, b: ["run", "--controller", "lqr", "--set", "plant.m=-1e400"],
     "--set plant.m: -1e400 is not finite"),
    ("set-unknown-variable", lambda d, b: ["run", "--controller", "lqr", "--set", "plant.no_such=1"],
     "--set: parameters of 'plant': FMU 'plant' (HfvPlant.fmu) has no variable 'no_such'"),
    ("set-an-input-a-connection-drives", lambda d, b: ["run", "--controller", "lqr", "--set", "plant.Phi=0.2"],
     "--set: parameters of 'plant': 'plant.Phi' is an input driven by the connection controller.Phi -> plant.Phi, "
     "which overwrites it at every step; set a parameter instead"),
    ("scenario-parameter-an-input-a-connection-drives", lambda d, b: (d / "scenarios" / "p.toml").write_text(
        NOMINAL.replace("[parameters.plant]", "[parameters.plant]\ndelta_e = 0.1")) and
     ["run", "--controller", "lqr", "--scenario", "scenarios/p.toml"],
     "scenarios/p.toml [parameters.plant]: parameters of 'plant': 'plant.delta_e' is an input driven by the "
     "connection controller.delta_e -> plant.delta_e"),
    ("scenario-a-directory", lambda d, b: ["run", "--controller", "lqr", "--scenario", "scenarios/"],
     "argument --scenario: scenarios/: is a directory, not a scenario file"),
    ("scenario-name-of-a-directory", lambda d, b: ["run", "--controller", "lqr", "--scenario", "scenarios"],
     "scenarios: is a directory, not a scenario file"),
    ("system-a-directory", lambda d, b: (d / "scenarios" / "s.toml").write_text(
        NOMINAL.replace('"hfv-system.toml"', '"."')) and
     ["run", "--controller", "lqr", "--scenario", "scenarios/s.toml"],
     "scenarios: is a directory, not a system file"),
    ("system-fmu-a-directory", lambda d, b: ["run", "--controller", "lqr", "--scenario", _system_edited(
        d, 'plant = "builtin:plant"', 'plant = "/"')], "FMU 'plant': /: is a directory, not an FMU file"),
    ("controller-a-directory", lambda d, b: ["run", "--controller", "scenarios/"],
     "scenarios/: is a directory, not a controller FMU file"),
    ("plant-a-directory", lambda d, b: ["run", "--controller", "lqr", "--plant", "scenarios"],
     "argument --plant: scenarios: is a directory, not an FMU file"),
    ("check-controller-a-directory", lambda d, b: ["check-controller", "scenarios"],
     "argument fmu: scenarios: is a directory, not an FMU file"),
    ("check-controller-system-a-directory", lambda d, b: ["check-controller", "--system", "scenarios",
                                                          str(b / "LqrController.fmu")],
     "argument --system: scenarios: is a directory, not a system file"),
    ("uncertainty-a-directory", lambda d, b: ["campaign", "--controller", "lqr", "--samples", "2", "--uncertainty",
                                              "scenarios"],
     "argument --uncertainty: scenarios: is a directory, not an uncertainty file"),
    ("tls-file-a-directory", lambda d, b: ["campaign", "--controller", "lqr", "--samples", "2", "--tls-ca-file",
                                           "scenarios", "--tls-cert", "scenarios", "--tls-key", "scenarios"],
     "TLS CA file scenarios: is a directory, not a PEM file"),
    ("trim-a-directory", lambda d, b: ["trim", "--fmu", "scenarios"],
     "argument --fmu: scenarios: is a directory, not an FMU file"),
    ("controller-model-exchange-only", lambda d, b: ["run", "--controller", _model_exchange_only(
        d, b / "HfvPlant.fmu")], "FMU 'controller': ModelExchangeHfvPlant.fmu is a model-exchange FMU (FMI 2.0) "
                                 "with no co-simulation interface; hfv-cosim runs co-simulation FMUs"),
    ("plant-model-exchange-only-fmi3", lambda d, b: ["run", "--controller", "lqr", "--plant", _model_exchange_only(
        d, b / "HfvPlant-fmi3.fmu")], "FMU 'plant': ModelExchangeHfvPlant-fmi3.fmu is a model-exchange FMU "
                                      "(FMI 3.0) with no co-simulation interface"),
    ("check-controller-model-exchange-only", lambda d, b: ["check-controller", "--static", _model_exchange_only(
        d, b / "HfvPlant.fmu")], Violation("ModelExchangeHfvPlant.fmu: it is a model-exchange FMU (FMI 2.0) with no "
                                           "co-simulation interface; hfv-cosim runs co-simulation FMUs")),
    ("check-controller-missing", lambda d, b: ["check-controller", "missing.fmu"], "missing.fmu: no such file"),
    ("export-ssp-into-a-directory", lambda d, b: (d / "out").mkdir() or ["export-ssp", "--out", "out"],
     "out: is a directory, cannot write the output file there"),
    ("export-ssp-unwritable", lambda d, b: (d / "plain").write_text("x") and
     ["export-ssp", "--out", "plain/system.ssp"], "plain: is a file, not a directory"),
    ("trim-a-controller", lambda d, b: ["trim", "--fmu", str(b / "SacdController.fmu")],
     "SacdController.fmu: not a plant FMU (it lacks the plant's variables"),
    ("controller-fmi1", lambda d, b: ["run", "--controller", _described(d, b / "LqrController.fmu",
                                                                       'fmiVersion="2.0"', 'fmiVersion="1.0"')],
     "it is an FMI 1.0 FMU; FMI 2.0 and 3.0 are supported"),
    ("controller-no-version", lambda d, b: ["run", "--controller", _described(d, b / "LqrController.fmu",
                                                                             'fmiVersion="2.0"', "")],
     "its modelDescription.xml has no fmiVersion attribute"),
    ("controller-fmi3-scalar-variables", lambda d, b: ["run", "--controller", _described(
        d, b / "LqrController.fmu", 'fmiVersion="2.0"', 'fmiVersion="3.0"')],
     "its fmiVersion is 3.0 but its ModelVariables hold <ScalarVariable> elements"),
    ("check-controller-fmi1", lambda d, b: ["check-controller", "--static", _described(
        d, b / "LqrController.fmu", 'fmiVersion="2.0"', 'fmiVersion="1.0"')],
     Violation("EditedLqrController.fmu: it is an FMI 1.0 FMU; FMI 2.0 and 3.0 are supported")),
    ("optional-record-unknown-fmu", lambda d, b: ["run", "--controller", "lqr", "--scenario", _system_edited(
        d, "optional_record = [\n", 'optional_record = [\n  "engine.thrust",\n')],
     "optional record 'engine.thrust': no FMU named 'engine'"),
    ("order-empty", lambda d, b: ["run", "--controller", "lqr", "--scenario", _system_edited(
        d, 'order = ["reference", "controller", "plant"]', "order = []")], "'order' is empty"),
    ("out-empty", lambda d, b: ["run", "--controller", "lqr", "--out", ""], "--out is empty"),
    ("compare-out-empty", lambda d, b: ["compare", "--out", ""], "--out is empty"),
]


def test_every_class_of_bad_input_is_refused_in_seconds_before_anything_runs(scratch, build_dir, tmp_path):
    cwd, env = scratch
    temp = tmp_path / "tmp"
    temp.mkdir()
    env = dict(env, TMPDIR=str(temp))

    results = run_each_in_a_folder(cwd, env, CASES, lambda setup, d: setup(d, build_dir))
    wrong = []
    for name, args, expected, proc, seconds, d in results:
        lines = proc.stderr.strip().splitlines()
        if isinstance(expected, Violation):  # check-controller: a violation, listed on stdout, exit 1
            if not (proc.returncode == 1 and f"  {expected}\n" in proc.stdout and not lines):
                wrong.append(f"{name}: exit {proc.returncode}: {proc.stdout.strip()[-500:]}")
        elif not (proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("hfv-cosim: error: ")
                  and expected in lines[0]):
            wrong.append(f"{name}: exit {proc.returncode}: {proc.stderr.strip()[-500:]}")
        assert_no_fatal_output(proc.stderr + proc.stdout)
        assert seconds < 15, f"{name} took {seconds:.1f} s"
        assert not list(d.rglob("result.csv*")), f"{name}: something was simulated"
    assert not wrong, "\n".join(wrong)
    assert list(temp.iterdir()) == []  # no unpacked FMU folder left behind


@pytest.mark.parametrize("args", [["run", "--help"], ["campaign", "--help"]])
def test_help_exits_0(args, capsys):
    from cosim.cli import main

    assert main(args) == 0


def test_a_bug_is_one_line_exit_3_and_the_traceback_in_a_file(monkeypatch, capsys, tmp_path):
    """The last line of defence of the CLI: an exception nobody expected (here planted) is not a traceback."""
    import cosim.cli
    from cosim.cli import main

    def planted(*args, **kwargs):
        raise ZeroDivisionError("planted for the test")

    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.delenv("HFV_COSIM_DEBUG", raising=False)
    monkeypatch.setattr(cosim.cli, "run_scenario", planted)
    assert main(["run"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "internal error (a bug, please report it): ZeroDivisionError: planted" in err[0]
    saved = Path(err[0].rsplit("traceback saved in ", 1)[1])
    assert saved.parent == tmp_path and "planted for the test" in saved.read_text()


def test_init_into_a_directory_with_other_files_says_so_and_leaves_them(scratch):
    cwd, env = scratch
    mine = cwd / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("my notes")
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "init", "mine"], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "wrote 6 files into mine:" in proc.stdout
    assert "mine already held 1 other entry, left as they are: notes.txt" in proc.stdout
    assert (mine / "notes.txt").read_text() == "my notes" and (mine / "scenarios" / "nominal.toml").is_file()


def test_a_folder_named_like_a_scenario_does_not_hide_the_scenario(scratch):
    """A folder 'nominal' where the command runs (an earlier run's output, say) is no scenario file: the name still
    finds scenarios/nominal.toml."""
    cwd, env = scratch
    (cwd / "nominal").mkdir()
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--controller", "lqr", "--scenario", "nominal",
                           "--stop-time", "0.05", "--no-figures", "--out", "out"], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((cwd / "out" / "metrics.json").read_text())["scenario"] == "nominal"
