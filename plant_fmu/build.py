"""Build HfvPlant.fmu: generate the variable tables, compile with gcc, zip reproducibly.

The default initial state and inputs of the FMU are its own trim point: the
builder compiles once with the seed's rounded initial condition, trims that
binary through its model-exchange derivatives (`trim.py`) and compiles again
with the trim baked in as start values.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

import fmpy
from fmpy import read_model_description

from . import codegen
from .trim import trim
from .variables import MODEL_NAME, VARIABLES, Variable, with_starts

C_DIR = Path(__file__).parent / "c"
MODEL_DIR = C_DIR / "hfv"
DEFAULT_OUT = Path("build") / "fmus"
# -std=c99 already turns floating-point contraction off in GCC (-std=gnu99 would not); it is said
# explicitly so that no target fuses multiply-adds: the same bits on x86_64, aarch64 and win64.
CFLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-fvisibility=hidden",
          "-Wall", "-Wextra", "-Wpedantic", "-Werror"]
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
# FMI 2.0 platforms: the compiler, the library suffix, the Debian package that provides the compiler, and
# flags (no PE timestamp, no image base hashed from the temporary path, no symbols: byte-reproducible).
PLATFORMS = {
    "linux64": (os.environ.get("CC", "gcc"), ".so", "gcc", []),
    "win64": ("x86_64-w64-mingw32-gcc", ".dll", "gcc-mingw-w64-x86-64",
              ["-Wl,--no-insert-timestamp", "-Wl,--disable-auto-image-base", "-s"]),
}
NATIVE = "linux64"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


class BuildError(RuntimeError):
    """The FMU could not be built (compiler missing or failing, trim impossible)."""


def fmi_headers_dir() -> Path:
    """The FMI 2.0 headers shipped with FMPy."""

    path = Path(fmpy.__file__).parent / "c-code"
    if not (path / "fmi2Functions.h").exists():
        raise BuildError(f"FMI 2.0 headers not found in {path}")
    return path


def write_sources(dest: Path, variables: tuple[Variable, ...] = VARIABLES) -> list[Path]:
    """Write every C source and header of the FMU, generated ones included, into dest.

    Returns the C files to compile. The same set goes into the FMU's sources/.
    """
    dest.mkdir(parents=True, exist_ok=True)
    guid = codegen.guid_for(variables)
    (dest / "model_variables.h").write_text(codegen.c_header(variables, guid))
    (dest / "model_variables.c").write_text(codegen.c_table(variables))
    for name in ("fmi2_glue.c", "solver.c", "model.h", "solver.h"):
        shutil.copyfile(C_DIR / name, dest / name)
    shutil.copyfile(MODEL_DIR / "model.c", dest / "model.c")
    for name in FMI_HEADERS:
        shutil.copyfile(fmi_headers_dir() / name, dest / name)
    return [dest / f for f in codegen.GENERIC_SOURCES + codegen.MODEL_SOURCES]


def available_platforms() -> list[str]:
    """The platforms whose compiler is on this machine (the native one always first)."""
    return [NATIVE] + [p for p, (cc, *_) in PLATFORMS.items() if p != NATIVE and shutil.which(cc)]


def compile_shared(sources: list[Path], output: Path, extra_flags: list[str] | None = None,
                   platform: str = NATIVE) -> None:
    """Compile the sources into a shared library for a platform with the project's warning flags."""
    cc, _, package, flags = PLATFORMS[platform]
    if shutil.which(cc) is None:
        raise BuildError(f"{platform}: C compiler '{cc}' not found (Debian package {package})")
    if platform != NATIVE:  # -fPIC and ELF visibility mean nothing to the PE linker (and -Werror would object)
        flags = [f for f in CFLAGS if f not in ("-fPIC", "-fvisibility=hidden")] + flags
    else:
        flags = [*CFLAGS, *flags]
    cmd = [cc, *flags, *(extra_flags or []), "-shared", "-I", str(sources[0].parent),
           "-o", str(output), *map(str, sources), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True, start_new_session=True)  # Ctrl-C: finish, then stop
    if proc.returncode != 0:
        errors = [line for line in proc.stderr.splitlines() if "error" in line] or [proc.stderr.strip()]
        raise BuildError(f"compiling {MODEL_NAME} failed: {errors[0]}")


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


def _package(variables: tuple[Variable, ...], fmu: Path, work: Path, platforms: list[str] = (NATIVE,)) -> None:
    src = work / "sources"
    if src.exists():
        shutil.rmtree(src)
    sources = write_sources(src, variables)
    files: dict[str, Path | str] = {
        "modelDescription.xml": codegen.model_description(variables, codegen.guid_for(variables)),
    }
    for platform in platforms:
        binary = work / platform / f"{MODEL_NAME}{PLATFORMS[platform][1]}"
        binary.parent.mkdir(exist_ok=True)
        compile_shared(sources, binary, platform=platform)
        files[f"binaries/{platform}/{binary.name}"] = binary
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
    """Hash of everything the FMU is built from, to tell whether a built FMU is current."""
    h = hashlib.sha256()
    here = Path(__file__).parent
    for path in sorted([*C_DIR.rglob("*.[ch]"), *here.glob("*.py")]):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    for name in FMI_HEADERS:
        h.update((fmi_headers_dir() / name).read_bytes())
    return h.hexdigest()


def build(out_dir: Path | str = DEFAULT_OUT, platforms: list[str] | None = None) -> Path:
    """Build HfvPlant.fmu into out_dir (trimmed defaults) and return its path.

    platforms: the binaries to carry (default: every platform whose compiler is here; the native one always).
    """
    unknown = [p for p in platforms or () if p not in PLATFORMS]
    if unknown:
        raise BuildError(f"unknown platform '{unknown[0]}' (known: {', '.join(PLATFORMS)})")
    platforms = list(dict.fromkeys([NATIVE, *(platforms or available_platforms())]))

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu = out_dir / f"{MODEL_NAME}.fmu"
    with tempfile.TemporaryDirectory(prefix="hfv-build-") as tmp:
        work = Path(tmp)
        provisional = work / f"{MODEL_NAME}.untrimmed.fmu"
        _package(VARIABLES, provisional, work)
        seed = {v.name: v.start for v in VARIABLES}
        point = trim(provisional, V=seed["V_init"], h=seed["h_init"])
        _package(with_starts(point.start_values()), fmu, work, platforms)
    (out_dir / f".{MODEL_NAME}.digest").write_text(inputs_digest())
    return fmu


def ensure_built(out_dir: Path | str = DEFAULT_OUT) -> Path:
    """The path of a current HfvPlant.fmu in out_dir, built first if missing or stale."""
    out_dir = Path(out_dir)
    fmu = out_dir / f"{MODEL_NAME}.fmu"
    stamp = out_dir / f".{MODEL_NAME}.digest"
    if fmu.exists() and stamp.exists() and stamp.read_text() == inputs_digest():
        return fmu
    return build(out_dir)
