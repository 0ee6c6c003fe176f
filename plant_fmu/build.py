"""Build the native FMUs (plant and reference generator, FMI 2.0 and 3.0): generate the variable tables,
compile with gcc and the cross-compilers, zip reproducibly.

The default initial state and inputs of the FMU are its own trim point: the
builder compiles once with the seed's rounded initial condition, trims that
binary through its model-exchange derivatives (`trim.py`) and compiles again
with the trim baked in as start values.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import signal
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path
from typing import NamedTuple

import fmpy
from fmpy import read_model_description

from . import codegen
from .trim import trim
from .reference_variables import REFERENCE
from .tables import ModelSpec
from .variables import MODEL_NAME, PLANT, VARIABLES, with_starts

C_DIR = Path(__file__).parent / "c"
DEFAULT_OUT = Path("build") / "fmus"
# -std=c99 already turns floating-point contraction off in GCC (-std=gnu99 would not); it is said
# explicitly so that no target fuses multiply-adds: the same bits on x86_64, aarch64 and win64.
CFLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-fvisibility=hidden",
          "-Wall", "-Wextra", "-Wpedantic", "-Werror"]
FMI_HEADERS = {2: ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
               3: ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")}
FMU_NAMES = PLANT.fmu_names
NATIVE_MODELS = (PLANT, REFERENCE)  # what `build` builds, each in every FMI version
FMI_VERSIONS = tuple(FMU_NAMES)


class Target(NamedTuple):
    """A platform the FMUs can carry a binary for."""

    cc: str
    suffix: str
    package: str  # the Debian package that provides the compiler
    flags: tuple[str, ...]
    fmi2: str | None  # the platform folder in an FMI 2.0 FMU (FMI 2.0 names no aarch64 platform)


# Targets by their FMI 3.0 platform tuple. The PE flags make the DLL byte-reproducible: no timestamp,
# no image base hashed from the temporary path, no symbols.
TARGETS = {
    "x86_64-linux": Target(os.environ.get("CC", "gcc"), ".so", "gcc", (), "linux64"),
    "x86_64-windows": Target("x86_64-w64-mingw32-gcc", ".dll", "gcc-mingw-w64-x86-64",
                             ("-Wl,--no-insert-timestamp", "-Wl,--disable-auto-image-base", "-s"), "win64"),
    "aarch64-linux": Target("aarch64-linux-gnu-gcc", ".so", "gcc-aarch64-linux-gnu", (), None),
}
NATIVE = "x86_64-linux"
ALIASES = {t.fmi2: name for name, t in TARGETS.items() if t.fmi2}  # FMI 2.0 names accepted too
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


class BuildError(RuntimeError):
    """The FMU could not be built (compiler missing or failing, trim impossible)."""


def fmi_headers_dir() -> Path:
    """The FMI 2.0 and 3.0 headers shipped with FMPy."""

    path = Path(fmpy.__file__).parent / "c-code"
    missing = [h for hs in FMI_HEADERS.values() for h in hs if not (path / h).exists()]
    if missing:
        raise BuildError(f"FMI header {missing[0]} not found in {path}")
    return path


def write_sources(dest: Path, model: ModelSpec = PLANT, fmi_version: int = 2) -> list[Path]:
    """Write every C source and header of a model's FMU of one FMI version, generated ones included, into dest.

    Returns the C files to compile. The same set goes into the FMU's sources/, with all.c (which
    includes them all, for importers that compile one file) and, for FMI 3.0, buildDescription.xml.
    """
    dest.mkdir(parents=True, exist_ok=True)
    guid = codegen.guid_for(model)
    (dest / "model_variables.h").write_text(codegen.c_header(model, guid))
    (dest / "model_variables.c").write_text(codegen.c_table(model))
    files = codegen.source_files(fmi_version)
    for name in (*files, *codegen.HEADERS):
        if not (dest / name).exists():
            shutil.copyfile(C_DIR / model.c_dir / name if name == "model.c" else C_DIR / name, dest / name)
    for name in FMI_HEADERS[fmi_version]:
        shutil.copyfile(fmi_headers_dir() / name, dest / name)
    (dest / "all.c").write_text(codegen.all_c(files))
    if fmi_version == 3:
        (dest / "buildDescription.xml").write_text(codegen.build_description(model.name, files))
    return [dest / f for f in files]


def resolve_platforms(platforms: list[str] | None) -> list[str]:
    """The targets to build: the native one always, then those asked for (FMI 2.0 names accepted), or by
    default every target whose compiler is on this machine."""
    if platforms is None:
        return [NATIVE] + [p for p, t in TARGETS.items() if p != NATIVE and shutil.which(t.cc)]
    unknown = [p for p in platforms if p not in TARGETS and p not in ALIASES]
    if unknown:
        raise BuildError(f"unknown platform '{unknown[0]}' (known: {', '.join([*TARGETS, *ALIASES])})")
    return list(dict.fromkeys([NATIVE, *(ALIASES.get(p, p) for p in platforms)]))


def available_platforms() -> list[str]:
    """The targets whose compiler is on this machine (the native one always first)."""
    return resolve_platforms(None)


def die_with_parent() -> None:
    """In a build's child process, before it runs its program (a preexec_fn): the kernel ends it when the process
    that started it dies, so that a command killed mid-build leaves no compiler running (Linux; elsewhere nothing)."""
    try:
        ctypes.CDLL(None).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def compile_shared(sources: list[Path], output: Path, extra_flags: list[str] | None = None,
                   platform: str = NATIVE, name: str = MODEL_NAME) -> None:
    """Compile the sources into a shared library for a target with the project's warning flags."""
    target = TARGETS[platform]
    if shutil.which(target.cc) is None:
        raise BuildError(f"{platform}: C compiler '{target.cc}' not found (Debian package {target.package})")
    if target.suffix == ".dll":  # -fPIC and ELF visibility mean nothing to the PE linker (and -Werror would object)
        flags = [f for f in CFLAGS if f not in ("-fPIC", "-fvisibility=hidden")] + list(target.flags)
    else:
        flags = [*CFLAGS, *target.flags]
    cmd = [target.cc, *flags, *(extra_flags or []), "-shared", "-I", str(sources[0].parent),
           "-o", str(output), *map(str, sources), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True, start_new_session=True,  # Ctrl-C: finish, then stop
                          preexec_fn=die_with_parent)
    if proc.returncode != 0:
        errors = [line for line in proc.stderr.splitlines() if "error" in line] or [proc.stderr.strip()]
        raise BuildError(f"compiling {name} for {platform} failed: {errors[0]}")


def _zip(fmu: Path, files: dict[str, Path | str]) -> None:
    """Write a zip with fixed timestamps and order, atomically."""
    tmp = fmu.with_name(fmu.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for arcname in sorted(files):
            content = files[arcname]
            data = content.encode() if isinstance(content, str) else Path(content).read_bytes()
            info = zipfile.ZipInfo(arcname, date_time=_ZIP_DATE)
            info.external_attr = 0o644 << 16
            info.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(info, data)
    os.replace(tmp, fmu)


def _package(model: ModelSpec, fmu: Path, work: Path, fmi_version: int = 2,
             platforms: list[str] = (NATIVE,)) -> None:
    src = work / f"{model.name}-sources-fmi{fmi_version}"
    if src.exists():
        shutil.rmtree(src)
    sources = write_sources(src, model, fmi_version)
    guid = codegen.guid_for(model)
    description = (codegen.model_description(model, guid) if fmi_version == 2
                   else codegen.model_description_fmi3(model, guid))
    files: dict[str, Path | str] = {"modelDescription.xml": description}
    for platform in platforms:
        folder = platform if fmi_version == 3 else TARGETS[platform].fmi2
        if folder is None:
            continue  # FMI 2.0 has no platform name for it
        binary = work / f"{model.name}-fmi{fmi_version}" / folder / f"{model.name}{TARGETS[platform].suffix}"
        binary.parent.mkdir(parents=True, exist_ok=True)
        compile_shared(sources, binary, platform=platform, name=model.name)
        files[f"binaries/{folder}/{binary.name}"] = binary
    for f in sorted(src.iterdir()):
        files[f"sources/{f.name}"] = f
    _zip(fmu, files)


def shipped_sources(fmu: Path | str, dest: Path) -> list[Path]:
    """Extract the sources/ of a built FMU into dest; returns the C files it lists."""

    dest.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(fmu) as z:
        for name in z.namelist():
            if name.startswith("sources/") and not name.endswith("/"):
                (dest / Path(name).name).write_bytes(z.read(name))
    files = read_model_description(str(fmu)).buildConfigurations[0].sourceFileSets[0].sourceFiles
    return [dest / f for f in files]


def inputs_digest() -> str:
    """Hash of everything the FMUs are built from, to tell whether built FMUs are current."""
    h = hashlib.sha256()
    here = Path(__file__).parent
    for path in sorted([*C_DIR.rglob("*.[ch]"), *here.glob("*.py")]):
        h.update(path.relative_to(here).as_posix().encode())  # two models each have a model.c
        h.update(path.read_bytes())
    for names in FMI_HEADERS.values():
        for name in names:
            h.update((fmi_headers_dir() / name).read_bytes())
    return h.hexdigest()


def describe_built(out_dir: Path | str = DEFAULT_OUT) -> list[dict]:
    """What `build` made in out_dir: each FMU's file, FMI version, platforms it carries and sha256."""
    out = []
    for version, name in [item for model in NATIVE_MODELS for item in model.fmu_names.items()]:
        fmu = Path(out_dir) / name
        with zipfile.ZipFile(fmu) as z:
            binaries = sorted({n.split("/")[1] for n in z.namelist() if n.startswith("binaries/") and n.count("/") > 1})
        out.append({"file": fmu, "fmi_version": f"{version}.0", "platforms": binaries,
                    "sha256": hashlib.sha256(fmu.read_bytes()).hexdigest()})
    return out


def build(out_dir: Path | str = DEFAULT_OUT, platforms: list[str] | None = None) -> Path:
    """Build the native FMUs into out_dir, each as FMI 2.0 and FMI 3.0: the plant (trimmed defaults) and the
    reference generator. Returns the FMI 2.0 plant's path.

    platforms: the binaries to carry (default: every target whose compiler is here; the native one always).
    The FMI 2.0 FMUs carry those FMI 2.0 has a platform name for.
    """
    platforms = resolve_platforms(platforms)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="hfv-build-") as tmp:
        work = Path(tmp)
        provisional = work / f"{MODEL_NAME}.untrimmed.fmu"
        _package(PLANT, provisional, work)
        seed = {v.name: v.start for v in VARIABLES}
        point = trim(provisional, V=seed["V_init"], h=seed["h_init"])
        trimmed = PLANT.with_variables(with_starts(point.start_values()))
        for model in (trimmed if m is PLANT else m for m in NATIVE_MODELS):
            for version, name in model.fmu_names.items():
                _package(model, out_dir / name, work, version, platforms)
    (out_dir / f".{MODEL_NAME}.digest").write_text(inputs_digest())
    return out_dir / FMU_NAMES[2]


def ensure_built(out_dir: Path | str = DEFAULT_OUT, fmi_version: int = 2, model: ModelSpec = PLANT) -> Path:
    """The path of a current native FMU (a model, an FMI version) in out_dir; all are built first if any is
    missing or stale."""
    out_dir = Path(out_dir)
    fmus = [out_dir / name for m in NATIVE_MODELS for name in m.fmu_names.values()]
    stamp = out_dir / f".{MODEL_NAME}.digest"
    if not (all(f.exists() for f in fmus) and stamp.exists() and stamp.read_text() == inputs_digest()):
        build(out_dir)
    return out_dir / model.fmu_names[fmi_version]
