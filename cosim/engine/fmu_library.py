"""The lifetime of an FMU's shared library and its unpacked folder in this process.

Why this exists (see docs/master.md, "Process exit with Python FMUs"): an FMU
built with pythonfmu 0.7 keeps its interpreter helper in a C++ static
`std::shared_ptr`, and empties that pointer again from a library destructor
(`__attribute__((destructor))`, the exported `finalizePythonInterpreter`).
glibc never unloads such a library on `dlclose` (it defines STB_GNU_UNIQUE
symbols, which make it non-deletable), so both run at process exit, in the wrong
order: the C++ runtime destroys the static first (freeing its 128-byte block),
then the destructor reads and decrements the freed block. Depending on what the
allocator has put there since, that is silent, a glibc abort ("corrupted
double-linked list", exit 134) or a segfault. Valgrind shows it every time.

The cure from outside: call the exported `finalizePythonInterpreter` ourselves,
once no instance of that library is alive and while the interpreter still runs.
It empties the pointer (destroying the helper cleanly); at exit both the static's
destructor and the library destructor then find an empty pointer. `release`
does that for one library when the master frees its instance; the `atexit` hook
does it for every pythonfmu library still mapped (loaded by FMPy's own
`simulate_fmu`, libcosim or a test), because Python's atexit handlers run
before the C runtime's.

An unpacked folder is deleted only once its library is unloaded; a library the
loader keeps (as above) has its folder deleted at interpreter exit instead.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import shutil
from pathlib import Path

PYTHONFMU_RELEASE = "finalizePythonInterpreter"

_deferred_dirs: list[str] = []


def is_loaded(library: Path | str) -> bool:
    """Whether the dynamic loader still has this shared library mapped (it is not loaded again to find out)."""
    try:
        handle = ctypes.CDLL(str(library), mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
    except OSError:
        return False
    _dlclose(handle._handle)  # RTLD_NOLOAD still counted one more reference
    return True


def _dlclose(handle: int) -> None:
    from _ctypes import dlclose  # CPython's own; not part of ctypes' public names

    dlclose(handle)


def release_python_state(lib: ctypes.CDLL) -> bool:
    """Empty a pythonfmu library's interpreter helper now (see the module doc); False if it has none."""
    fn = getattr(lib, PYTHONFMU_RELEASE, None)
    if fn is None:
        return False
    fn.restype, fn.argtypes = None, []
    fn()
    return True


def unload(lib: ctypes.CDLL) -> None:
    """Give back our reference to a library opened with ctypes.CDLL."""
    _dlclose(lib._handle)


def remove_unpacked(unzip_dir: str | None, library: Path | str | None) -> None:
    """Delete an FMU's unpacked folder now, or at interpreter exit if its library is still mapped."""
    if not unzip_dir:
        return
    if library is not None and is_loaded(library):
        _deferred_dirs.append(unzip_dir)
    else:
        shutil.rmtree(unzip_dir, ignore_errors=True)


def _mapped_libraries() -> list[str]:
    try:
        with open("/proc/self/maps") as f:
            fields = [line.split(None, 5) for line in f]
        # A library whose file was deleted after loading (FMPy removes its unpacked folders) is
        # still mapped, and the loader still knows it by its old name.
        paths = {x[5].strip().removesuffix(" (deleted)") for x in fields if len(x) == 6}
    except OSError:
        return []
    return sorted(p for p in paths if p.endswith(".so") and "/binaries/" in p)


def _at_exit() -> None:
    for path in _mapped_libraries():
        try:
            lib = ctypes.CDLL(path, mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
        except OSError:
            continue
        release_python_state(lib)
        _dlclose(lib._handle)
    for d in _deferred_dirs:
        shutil.rmtree(d, ignore_errors=True)


atexit.register(_at_exit)
