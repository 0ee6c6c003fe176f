"""Build the controller-side Python FMUs (reference generator, controllers) with pythonfmu.

Each FMU carries a copy of the laws under a package name derived from their
content (`hfv_laws_<hash>`): FMUs built from the same laws share it harmlessly
in one process, and neither collides with an installed `controller` package.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path

from fmpy import read_model_description

from plant_fmu import __version__
from plant_fmu.build import die_with_parent
from plant_fmu.trim import linearize, trim
from plant_fmu.variables import STATES

from .contract import CONTRACT_INPUTS
from .lqr import design
from .nbc_params import nbc_parameter_fields

HERE = Path(__file__).parent
FMU_SCRIPTS = HERE / "fmus"
LAW_MODULES = ("__init__.py", "contract.py", "reference.py", "lqr.py", "fuzzy.py", "critic.py",
               "backstepping_params.py", "sacd_params.py", "sacd_velocity.py", "sacd_altitude.py", "sacd.py",
               "rbf.py", "nbc_params.py", "nbc.py", "start_values.py")
WRAPPER_SUPPORT = "fmu_support.py"  # in fmus/, beside the wrappers; bundled into the laws package
IMPORT_LINE = "from controller import "
SUPPORT_IMPORT = "from controller.fmus import "


class ControllerBuildError(RuntimeError):
    """A controller FMU could not be built."""


def laws_digest() -> str:
    """Hash of the law modules and FMU scripts: names the bundled package and stamps builds."""
    h = hashlib.sha256(__version__.encode())  # the version is in every FMU's generationTool
    h.update(repr(python_library()).encode())  # the interpreter its binary is linked to (c_host_ready)
    for path in [*(HERE / m for m in LAW_MODULES), *sorted(FMU_SCRIPTS.glob("*.py")), Path(__file__),
                 HERE / "c" / "python_global.c"]:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def laws_package() -> str:
    return f"hfv_laws_{laws_digest()[:12]}"


def _forget_stale(package: str) -> str:
    """Lines for an FMU script: drop cached copies of the laws whose files are gone.

    Another of our FMUs, loaded earlier in the same process and since freed, may have left the
    package in sys.modules pointing into its deleted extraction directory; a submodule it never
    imported could then not be found. A live copy (same content, same hash) is kept and shared.
    """
    return (f"import os as _os, sys as _sys\n"
            f"for _m in [_m for _m in _sys.modules if _m == {package!r} or _m.startswith({package + '.'!r})]:\n"
            f"    if not _os.path.exists(getattr(_sys.modules[_m], '__file__', None) or ''):\n"
            f"        del _sys.modules[_m]\n")


def _build(script_name: str, out: Path, extra_files: dict[str, str] | None = None) -> Path:
    """Build in a fresh interpreter: one that has run Python FMUs holds their bundled copies of
    pythonfmu (without the binaries the builder packs) and of the laws on sys.path and in sys.modules."""

    out = Path(out).resolve()  # the builder runs in the project directory, not the caller's
    with tempfile.TemporaryDirectory(prefix="hfv-ctrl-args-") as tmp:
        extra = Path(tmp) / "extra.json"
        extra.write_text(json.dumps(extra_files or {}))
        proc = subprocess.run([sys.executable, "-m", "controller.build", script_name, str(out), str(extra)],
                              capture_output=True, text=True, cwd=HERE.parent, preexec_fn=die_with_parent,
                              start_new_session=True)  # a Ctrl-C waits for the build, not kills it half-done
    if proc.returncode != 0:
        lines = (proc.stderr or proc.stdout).strip().splitlines()
        raise ControllerBuildError(lines[-1] if lines else f"building {out.name} failed")
    return out


def _build_here(script_name: str, out: Path, extra_files: dict[str, str] | None = None) -> Path:
    from pythonfmu.builder import FmuBuilder  # only in the builder's fresh interpreter (see _build)

    out.parent.mkdir(parents=True, exist_ok=True)
    package = laws_package()
    with tempfile.TemporaryDirectory(prefix="hfv-ctrl-") as tmp:
        stage = Path(tmp)
        pkg = stage / package
        pkg.mkdir()
        for m in LAW_MODULES:
            shutil.copy2(HERE / m, pkg / m)
        shutil.copy2(FMU_SCRIPTS / WRAPPER_SUPPORT, pkg / WRAPPER_SUPPORT)
        source = (FMU_SCRIPTS / script_name).read_text()
        if IMPORT_LINE not in source:
            raise ControllerBuildError(f"{script_name}: no '{IMPORT_LINE}...' line to bind the laws")
        script = stage / "script" / script_name
        script.parent.mkdir()
        source = source.replace(SUPPORT_IMPORT, f"from {package} import ")
        script.write_text(source.replace(IMPORT_LINE, _forget_stale(package) + f"from {package} import ", 1))
        files = [pkg]
        for name, text in (extra_files or {}).items():
            (stage / name).write_text(text)
            files.append(stage / name)
        tmp_out = stage / "out"
        tmp_out.mkdir()
        sys.path.insert(0, str(stage))  # the builder imports the script, which imports the laws
        try:
            built = FmuBuilder.build_FMU(script, dest=tmp_out, project_files=files)
        except Exception as exc:
            raise ControllerBuildError(f"building {out.name} from {script_name}: {exc}") from exc
        finally:
            sys.path.remove(str(stage))
        partial = out.with_suffix(".fmu.part")
        _stamp_generation_tool(Path(built), partial)
        os.replace(partial, out)
    return out


def _stamp_generation_tool(built: Path, dest: Path) -> None:
    """Copy an FMU, its modelDescription's generationTool saying which hfv-cosim built it (with what), and its
    linux64 binary made loadable by a plain C host where possible (`c_host_ready`)."""
    with zipfile.ZipFile(built) as src, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as out:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = re.sub(rb'generationTool="([^"]*)"',
                              lambda m: b'generationTool="hfv-cosim %s (%s)"' % (__version__.encode(), m.group(1)),
                              data, count=1)
            if item.filename.startswith("binaries/linux64/") and item.filename.endswith(".so"):
                ready = c_host_ready(data)
                if ready is not None:
                    data, shim = ready
                    out.writestr(f"binaries/linux64/{PYTHON_GLOBAL_LIBRARY}", shim)
            out.writestr(item, data)


PYTHON_GLOBAL_SOURCE = HERE / "c" / "python_global.c"
PYTHON_GLOBAL_LIBRARY = "libhfv_python_global.so"


def python_library() -> tuple[str, str] | None:
    """(soname, folder) of this interpreter's shared library, or None when the interpreter is linked statically
    (a Python FMU's binary must then not load a second copy of it)."""
    soname, folder = sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LIBDIR")
    if not (sysconfig.get_config_var("Py_ENABLE_SHARED") and soname and folder and (Path(folder) / soname).exists()):
        return None
    return soname, folder


def c_host_ready(binary: bytes) -> tuple[bytes, bytes] | None:
    """A pythonfmu binary that a plain C host (fmusim, OMSimulator's command line) loads without LD_PRELOAD,
    and the small library it then needs beside it; None where that cannot be done here (a static interpreter,
    no patchelf or gcc), and the binary stays as pythonfmu built it.

    pythonfmu's binary calls the interpreter but is not linked against it. The copy gets DT_NEEDED entries
    for the interpreter's library and for PYTHON_GLOBAL_LIBRARY (controller/c/python_global.c, which puts
    the interpreter's symbols in the global scope for its extension modules), and a RUNPATH of its own
    folder and the interpreter's: it runs where this Python is installed. pythonfmu's sources are untouched.
    """
    link, gcc, patchelf = python_library(), shutil.which("gcc"), patchelf_program()
    if not (link and patchelf and gcc):
        return None
    soname, folder = link
    with tempfile.TemporaryDirectory(prefix="hfv-c-host-") as tmp:
        so, shim = Path(tmp) / "fmu.so", Path(tmp) / PYTHON_GLOBAL_LIBRARY
        so.write_bytes(binary)
        try:
            subprocess.run([gcc, "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2", "-shared", "-fPIC",
                            f'-DPYTHON_LIBRARY="{soname}"', str(PYTHON_GLOBAL_SOURCE), "-o", str(shim), "-ldl"],
                           check=True, capture_output=True)
            subprocess.run([patchelf, "--add-needed", PYTHON_GLOBAL_LIBRARY, "--add-needed", soname,
                            "--set-rpath", f"$ORIGIN:{folder}", str(so)], check=True, capture_output=True)
        except (OSError, subprocess.CalledProcessError) as exc:  # the FMU is then pythonfmu's, as it comes
            print(f"controller build: the binary stays as pythonfmu made it ({exc})", file=sys.stderr)
            return None
        return so.read_bytes(), shim.read_bytes()


def patchelf_program() -> str | None:
    """pip's patchelf: in this environment's scripts (a venv need not be activated, or --user), else on PATH."""
    for folder in (sysconfig.get_path("scripts"), sysconfig.get_path("scripts", f"{os.name}_user"),
                   str(Path(sys.executable).parent)):
        candidate = Path(folder or "") / "patchelf"
        if folder and candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    return shutil.which("patchelf")


def _stamped(out: Path, key: str, make) -> Path:
    stamp = out.parent / f".{out.stem}.digest"
    if out.exists() and stamp.exists() and stamp.read_text() == key:
        return out
    make()
    stamp.write_text(key)
    return out


def build_reference(out_dir: Path | str) -> Path:
    """HfvReference.fmu in out_dir (rebuilt only when the laws changed)."""
    out = Path(out_dir) / "HfvReference.fmu"
    return _stamped(out, laws_digest(), lambda: _build("hfv_reference_fmu.py", out))


def trim_inputs(point) -> dict[str, float]:
    """Start values of the controller contract's inputs: level flight at the trim point, the references on it.

    An importer that steps a controller before connecting it (FMPy's simulate_ssp, a tool's
    preview) then feeds it a flying vehicle, not V = 0.
    """
    values = {"V": point.V, "h": point.h, "gamma": 0.0, "theta": point.alpha, "Q": 0.0, "V_ref": point.V,
              "V_ref_dot": 0.0, "h_ref": point.h, "h_ref_dot": 0.0, "h_ref_ddot": 0.0}
    assert set(values) == set(CONTRACT_INPUTS)
    return values


def lqr_design(plant_fmu: Path | str) -> dict:
    """Trim, linearize and design the LQR gains from the plant FMU: the parameters the FMU bakes in."""


    point = trim(plant_fmu)
    a, b = linearize(plant_fmu, point)
    gains = design(a, b, STATES)
    return {"gains": gains, "Phi_trim": point.Phi, "delta_e_trim": point.delta_e,
            "theta_trim": point.alpha, "V_trim": point.V, "h_trim": point.h, "input_starts": trim_inputs(point)}


def _build_from_plant(fmu_name: str, script: str, baked_file: str, defaults, out_dir, plant_fmu) -> Path:
    """A controller FMU whose baked defaults (a JSON resource) come from the plant FMU; rebuilt when either changes."""
    out = Path(out_dir) / fmu_name
    plant_digest = hashlib.sha256(Path(plant_fmu).read_bytes()).hexdigest()

    def make():
        _build(script, out, {baked_file: json.dumps(defaults(plant_fmu), indent=1, sort_keys=True)})

    return _stamped(out, laws_digest() + plant_digest, make)


def build_lqr(out_dir: Path | str, plant_fmu: Path | str) -> Path:
    """LqrController.fmu in out_dir, its gains designed on plant_fmu's linearization at trim."""
    return _build_from_plant("LqrController.fmu", "hfv_lqr_fmu.py", "lqr_design.json", lqr_design, out_dir, plant_fmu)


def sacd_defaults(plant_fmu: Path | str) -> dict:
    """The SACD parameters taken from the plant at build time: trim inputs and control effectiveness."""

    point = trim(plant_fmu)
    _, b = linearize(plant_fmu, point)
    return {"Phi_trim": point.Phi, "delta_e_trim": point.delta_e,
            "b_V": float(b[STATES.index("V"), 0]), "b_Q": float(b[STATES.index("Q"), 1]),
            "input_starts": trim_inputs(point)}


def build_sacd(out_dir: Path | str, plant_fmu: Path | str) -> Path:
    """SacdController.fmu in out_dir, its trim inputs and effectiveness estimates from plant_fmu."""
    return _build_from_plant("SacdController.fmu", "hfv_sacd_fmu.py", "sacd_defaults.json", sacd_defaults,
                             out_dir, plant_fmu)


def nbc_defaults(plant_fmu: Path | str) -> dict:
    """The NBC parameters taken from the plant at build time: the trim inputs and the actuator limits."""


    start = {v.name: float(v.start) for v in read_model_description(str(plant_fmu)).modelVariables
             if v.start is not None}
    own = {name for name, *_ in nbc_parameter_fields()} | {"input_starts"}
    defaults = {k: v for k, v in sacd_defaults(plant_fmu).items() if k in own}
    defaults.update({k: start[k] for k in ("Phi_min", "Phi_max", "delta_e_min", "delta_e_max")})
    return defaults


def build_nbc(out_dir: Path | str, plant_fmu: Path | str) -> Path:
    """NbcController.fmu in out_dir, its trim inputs and actuator limits from plant_fmu."""
    return _build_from_plant("NbcController.fmu", "hfv_nbc_fmu.py", "nbc_defaults.json", nbc_defaults,
                             out_dir, plant_fmu)


if __name__ == "__main__":  # python -m controller.build SCRIPT OUT EXTRA_JSON: what _build runs
    try:
        _build_here(sys.argv[1], Path(sys.argv[2]), json.loads(Path(sys.argv[3]).read_text()))
    except ControllerBuildError as exc:
        sys.exit(str(exc))
