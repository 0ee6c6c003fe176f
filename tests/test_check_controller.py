"""hfv-cosim check-controller: a valid FMU passes; each way of breaking the contract is named.

The static checks here; the smoke run with FMUs that crash, hang or leak in tests/test_supervision.py."""

from __future__ import annotations

import xml.etree.ElementTree as ET
import zipfile

import pytest

from cosim.cli import main


def check(capsys, path, *options: str) -> tuple[int, str]:
    code = main(["check-controller", str(path), "--static", *options])
    return code, capsys.readouterr().out


@pytest.mark.parametrize("name", ["lqr_fmu", "sacd_fmu"])
def test_bundled_controllers_obey_the_contract_and_pass_the_smoke_run(name, request, capsys, build_dir):
    code = main(["check-controller", str(request.getfixturevalue(name)), "--build-dir", str(build_dir)])
    out = capsys.readouterr().out
    assert code == 0 and "obeys the controller contract" in out
    assert "smoke run (2 s of nominal): 2000 steps, outputs finite" in out


def test_missing_output(test_fmu, capsys):
    code, out = check(capsys, test_fmu("hfv_test_half_controller"))
    assert code == 1 and "(1 violation)" in out and "output 'delta_e' is missing" in out


def test_wrong_causalities_and_missing_variables_are_all_listed(reference_fmu, capsys):
    code, out = check(capsys, reference_fmu)
    assert code == 1
    assert "'V_ref' has causality output, the contract needs input" in out
    assert "input 'V' is missing" in out and "output 'Phi' is missing" in out
    assert "(12 violations)" in out


def test_model_exchange_only(plant_fmu, tmp_path, capsys):
    me_only = tmp_path / "MeOnly.fmu"
    with zipfile.ZipFile(plant_fmu) as src, zipfile.ZipFile(me_only, "w") as dst:
        for item in src.namelist():
            data = src.read(item)
            if item == "modelDescription.xml":
                root = ET.fromstring(data)
                root.remove(root.find("CoSimulation"))
                data = ET.tostring(root, xml_declaration=True, encoding="UTF-8")
            dst.writestr(item, data)
    code, out = check(capsys, me_only)
    assert code == 1 and ("MeOnly.fmu: it is a model-exchange FMU (FMI 2.0) with no co-simulation interface; "
                          "hfv-cosim runs co-simulation FMUs") in out
    assert "input 'V_ref' is missing" in out  # the plant has none of the controller's variables either


def test_not_an_fmu_at_all(tmp_path, capsys):
    bogus = tmp_path / "notes.fmu"
    bogus.write_text("just text")
    code, out = check(capsys, bogus)
    assert code == 1 and "not an FMU (not a zip archive)" in out


def test_zip_without_model_description(tmp_path, capsys):
    empty = tmp_path / "Empty.fmu"
    with zipfile.ZipFile(empty, "w") as z:
        z.writestr("binaries/linux64/Empty.so", b"")
    code, out = check(capsys, empty)
    assert code == 1 and "no modelDescription.xml in the archive" in out


def test_a_missing_file_is_bad_input(tmp_path, capsys):
    assert main(["check-controller", str(tmp_path / "nothing.fmu")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hfv-cosim: error:") and "nothing.fmu: no such file" in err[0]
