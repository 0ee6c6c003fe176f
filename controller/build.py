"""Build the controller-side Python FMUs (reference generator, controllers) with pythonfmu.

Each FMU carries a copy of the laws under a package name derived from their
content (`hfv_laws_<hash>`): FMUs built from the same laws share it harmlessly
in one process, and neither collides with an installed `controller` package.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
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
from plant_fmu.build import die_with_parent, fmi_headers_dir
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
    h.update(repr(sorted(python_record().items())).encode())  # the interpreter its launcher starts
    for path in [*(HERE / m for m in LAW_MODULES), *sorted(FMU_SCRIPTS.glob("*.py")), Path(__file__),
                 *sorted((HERE / "c").glob("*.c"))]:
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
    linux64 binary behind this interpreter's launcher where one can be built (`python_launcher`)."""
    with zipfile.ZipFile(built) as src, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as out:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = re.sub(rb'generationTool="([^"]*)"',
                              lambda m: b'generationTool="hfv-cosim %s (%s)"' % (__version__.encode(), m.group(1)),
                              data, count=1)
            folder, _, name = item.filename.rpartition("/")
            if folder == "binaries/linux64" and name.endswith(".so"):
                model = name.removesuffix(".so")
                launcher = python_launcher(model)
                if launcher is not None:  # pythonfmu's binary goes beside it, under the name the launcher loads
                    real = zipfile.ZipInfo(f"{folder}/{model}{PYTHONFMU_SUFFIX}", item.date_time)
                    real.compress_type, real.external_attr = item.compress_type, item.external_attr
                    out.writestr(item, launcher)
                    item = real
            out.writestr(item, data)


PYTHON_LAUNCHER_SOURCE = HERE / "c" / "python_launcher.c"
PYTHONFMU_SUFFIX = ".pythonfmu.so"  # pythonfmu's own binary, renamed beside the launcher: Model.pythonfmu.so


def python_library() -> tuple[str, str] | None:
    """(soname, folder) of this interpreter's shared library, or None when the interpreter is linked statically
    (there is then no library for a C host to load)."""
    soname, folder = sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LIBDIR")
    if not (sysconfig.get_config_var("Py_ENABLE_SHARED") and soname and folder and (Path(folder) / soname).exists()):
        return None
    return soname, folder


def python_record() -> dict[str, str]:
    """The Python a controller FMU built here needs where no Python runs (a C host): this one.

    `executable` is sys.executable (a venv's own, so that the venv's site-packages come with it), `library` the
    absolute path of its shared library ('' for an interpreter linked statically, which a C host cannot load).
    """
    link = python_library()
    return {"version": platform.python_version(), "hexversion": f"0x{sys.hexversion:08x}",
            "executable": sys.executable or "", "library": str(Path(link[1]) / link[0]) if link else ""}


def _c_string(text: str) -> str:
    """A C string literal of text's bytes (a path may hold any byte but NUL)."""
    return '"' + "".join(chr(b) if 0x20 <= b < 0x7F and chr(b) not in '"\\?' else f"\\{b:03o}"
                         for b in os.fsencode(text)) + '"'


def python_launcher(model_identifier: str, record: dict[str, str] | None = None) -> bytes | None:
    """The linux64 binary of a Python FMU whose pythonfmu binary is `<model_identifier>.pythonfmu.so` beside it:
    controller/c/python_launcher.c, built for the Python of `record` (by default `python_record()`, this
    interpreter: its headers are compiled in). None, with a line on stderr, where it cannot be built here (no
    gcc, no Python headers): the FMU then keeps pythonfmu's binary as it comes.

    In a Python host it forwards every call to pythonfmu's binary; in a C host it first starts that Python,
    whatever PATH, PYTHONHOME, PYTHONPATH or an active venv say, or logs one line naming it and fails
    fmi2Instantiate where it is missing (docs/controllers.md, "The Python a controller FMU needs").
    """
    record = record or python_record()
    gcc, include = shutil.which("gcc"), sysconfig.get_paths()["include"]
    if not (gcc and record["executable"] and (Path(include) / "Python.h").exists()):
        print("controller build: no gcc, sys.executable or Python.h here: the binary stays as pythonfmu made it",
              file=sys.stderr)
        return None
    macros = {"HFV_MODEL": _c_string(model_identifier),
              "HFV_REAL_BINARY": _c_string(model_identifier + PYTHONFMU_SUFFIX),
              "HFV_PYTHON_VERSION": _c_string(record["version"]), "HFV_PYTHON_HEXVERSION": record["hexversion"],
              "HFV_PYTHON_EXECUTABLE": _c_string(record["executable"]),
              "HFV_PYTHON_LIBRARY": _c_string(record["library"])}
    with tempfile.TemporaryDirectory(prefix="hfv-launcher-") as tmp:
        so = Path(tmp) / "launcher.so"
        try:
            subprocess.run([gcc, "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2", "-shared", "-fPIC",
                            "-fvisibility=hidden", "-pthread", "-Wl,-z,defs", "-isystem", include,
                            f"-I{fmi_headers_dir()}", *(f"-D{k}={v}" for k, v in macros.items()),
                            str(PYTHON_LAUNCHER_SOURCE), "-o", str(so), "-ldl"],
                           check=True, capture_output=True, text=True)
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = getattr(exc, "stderr", None) or exc
            print(f"controller build: the binary stays as pythonfmu made it ({detail})", file=sys.stderr)
            return None
        return so.read_bytes()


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
