"""Raw FMI 2.0 calls through ctypes, with status codes returned instead of raised.

FMPy's wrappers raise on any status above Warning; a master that must react to
Discard, a fuzzer that must see every status, and a benchmark that wants the
bare cost of a call need the C functions as they are. Also: callbacks whose
logger keeps the FMU's messages, usable with FMPy's `instantiate(callbacks=...)`.
"""

from __future__ import annotations

import ctypes
import xml.etree.ElementTree as ET
import zipfile
from ctypes import POINTER, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from fmpy import calloc, free
from fmpy.fmi2 import (
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2EventInfo,
)

STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
ModelExchange, CoSimulation = 0, 1
DoStepStatus, PendingStatus, LastSuccessfulTime, Terminated = 0, 1, 2, 3


@dataclass
class LogRecord:
    instance: str
    status: int
    category: str
    message: str

    def __str__(self) -> str:
        return f"[{STATUS[self.status] if 0 <= self.status < 6 else self.status}] {self.message}"


class LogCapture:
    """A logger that stores every message (optionally echoing them): `callbacks` for FMI 2.0 and
    `fmi3_callback` (a log-message function, which FMPy's FMI 3 classes wrap) for FMI 3.0."""

    def __init__(self, echo: bool = False, name: str = ""):
        self.records: list[LogRecord] = []
        self.echo = echo

        def log(env, instance, status, category, message):
            rec = LogRecord((instance or b"").decode(errors="replace"), status,
                            (category or b"").decode(errors="replace"),
                            (message or b"").decode(errors="replace"))
            self.records.append(rec)
            if self.echo:
                print(rec)

        def log3(env, status, category, message):  # FMI 3 names no instance: the capture's own name
            log(env, name.encode(), status, category, message)

        self.fmi3_callback = log3

        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        # Not FMPy's addLoggerProxy: it keeps one process-wide pointer to the last
        # Python logger registered, which dangles once that logger is collected.

    def last(self, min_status: int = 1) -> str:
        """The last message of at least the given status, or ''."""
        for rec in reversed(self.records):
            if rec.status >= min_status:
                return rec.message
        return ""

    def failure(self, min_status: int = 2, limit: int = 600) -> str:
        """The log lines of a failure: the records of at least `min_status` (Discard) at the end of the log,
        oldest first, each on one line, joined by ' | ' and cut to `limit` characters; '' if the last is not."""
        tail = []
        for rec in reversed(self.records):
            if rec.status < min_status:
                break
            tail.append(" ".join(rec.message.split()))
        text = " | ".join(reversed(tail))
        return text if len(text) <= limit else text[:limit - 3] + "..."

    def clear(self) -> None:
        self.records.clear()


_VR = POINTER(c_uint)
_DBL = POINTER(c_double)
_SIGNATURES = {
    "fmi2Instantiate": (c_void_p, [c_char_p, c_int, c_char_p, c_char_p, c_void_p, c_int, c_int]),
    "fmi2FreeInstance": (None, [c_void_p]),
    "fmi2SetDebugLogging": (c_int, [c_void_p, c_int, c_size_t, POINTER(c_char_p)]),
    "fmi2SetupExperiment": (c_int, [c_void_p, c_int, c_double, c_double, c_int, c_double]),
    "fmi2EnterInitializationMode": (c_int, [c_void_p]),
    "fmi2ExitInitializationMode": (c_int, [c_void_p]),
    "fmi2Terminate": (c_int, [c_void_p]),
    "fmi2Reset": (c_int, [c_void_p]),
    "fmi2GetReal": (c_int, [c_void_p, _VR, c_size_t, _DBL]),
    "fmi2SetReal": (c_int, [c_void_p, _VR, c_size_t, _DBL]),
    "fmi2GetInteger": (c_int, [c_void_p, _VR, c_size_t, POINTER(c_int)]),
    "fmi2GetFMUstate": (c_int, [c_void_p, POINTER(c_void_p)]),
    "fmi2SetFMUstate": (c_int, [c_void_p, c_void_p]),
    "fmi2FreeFMUstate": (c_int, [c_void_p, POINTER(c_void_p)]),
    "fmi2SerializedFMUstateSize": (c_int, [c_void_p, c_void_p, POINTER(c_size_t)]),
    "fmi2SerializeFMUstate": (c_int, [c_void_p, c_void_p, c_char_p, c_size_t]),
    "fmi2DeSerializeFMUstate": (c_int, [c_void_p, c_char_p, c_size_t, POINTER(c_void_p)]),
    "fmi2DoStep": (c_int, [c_void_p, c_double, c_double, c_int]),
    "fmi2GetRealStatus": (c_int, [c_void_p, c_int, _DBL]),
    "fmi2GetBooleanStatus": (c_int, [c_void_p, c_int, POINTER(c_int)]),
    "fmi2EnterEventMode": (c_int, [c_void_p]),
    "fmi2NewDiscreteStates": (c_int, [c_void_p, POINTER(fmi2EventInfo)]),
    "fmi2EnterContinuousTimeMode": (c_int, [c_void_p]),
    "fmi2CompletedIntegratorStep": (c_int, [c_void_p, c_int, POINTER(c_int), POINTER(c_int)]),
    "fmi2SetTime": (c_int, [c_void_p, c_double]),
    "fmi2SetContinuousStates": (c_int, [c_void_p, _DBL, c_size_t]),
    "fmi2GetDerivatives": (c_int, [c_void_p, _DBL, c_size_t]),
    "fmi2GetContinuousStates": (c_int, [c_void_p, _DBL, c_size_t]),
    "fmi2GetNominalsOfContinuousStates": (c_int, [c_void_p, _DBL, c_size_t]),
    "fmi2GetEventIndicators": (c_int, [c_void_p, _DBL, c_size_t]),
}


def archive_problem(fmu: Path | str) -> str | None:
    """What keeps a file from being unpacked as an FMU (not a zip, no modelDescription.xml, a member that
    would land outside the folder), or None."""

    fmu = Path(fmu)
    if fmu.is_dir():
        return "is a directory, not an FMU file"
    if not fmu.is_file():
        return "no such file"
    if not zipfile.is_zipfile(fmu):
        return "not an FMU (not a zip archive)"
    try:
        with zipfile.ZipFile(fmu) as z:
            names = z.namelist()
    except (zipfile.BadZipFile, OSError) as exc:
        return f"not an FMU (a broken zip archive: {exc})"
    if "modelDescription.xml" not in names:
        return "not an FMU (no modelDescription.xml in the archive)"
    for name in names:
        parts = PurePosixPath(name.replace("\\", "/")).parts
        if name.startswith(("/", "\\")) or ".." in parts or (parts and ":" in parts[0]):
            return f"the archive member '{name}' would be unpacked outside the FMU's folder"
    return None


# The elements of ModelVariables in each standard: FMI 2.0 wraps every variable in a ScalarVariable.
_FMI2_VARIABLES = {"ScalarVariable"}
_FMI3_VARIABLES = {"Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
                   "Boolean", "String", "Binary", "Enumeration", "Clock"}


def description_problem(fmu: Path | str) -> str | None:
    """What keeps an FMU's modelDescription.xml from being read as FMI 2.0 or 3.0 (one line), or None: not XML,
    not an fmiModelDescription, no or another fmiVersion, variables of the other standard."""
    try:
        with zipfile.ZipFile(fmu) as z:
            root = ET.fromstring(z.read("modelDescription.xml"))
    except ET.ParseError as exc:
        return f"its modelDescription.xml is not well-formed XML ({exc})"
    except (KeyError, zipfile.BadZipFile, OSError) as exc:
        return f"its modelDescription.xml cannot be read ({exc})"
    if root.tag != "fmiModelDescription":
        return f"its modelDescription.xml holds a <{root.tag}>, not an <fmiModelDescription>"
    version = root.get("fmiVersion")
    if version is None:
        return "its modelDescription.xml has no fmiVersion attribute"
    if version not in ("2.0", "3.0"):
        return f"it is an FMI {version} FMU; FMI 2.0 and 3.0 are supported"
    variables = root.find("ModelVariables")
    kinds = {child.tag for child in variables} if variables is not None else set()
    wrong = kinds - (_FMI2_VARIABLES if version == "2.0" else _FMI3_VARIABLES)
    if wrong:
        return (f"its fmiVersion is {version} but its ModelVariables hold <{sorted(wrong)[0]}> elements "
                f"({'FMI 2.0 has only <ScalarVariable>' if version == '2.0' else 'FMI 2.0 elements'})")
    return None


def fmu_problem(fmu: Path | str) -> str | None:
    """archive_problem, then description_problem: why a file cannot be read as an FMI 2.0 or 3.0 FMU, or None."""
    return archive_problem(fmu) or description_problem(fmu)


NATIVE_PLATFORM = "linux64"  # FMI 2.0's name of this machine's platform


def binary_path(unzip_dir: Path | str, model_identifier: str) -> Path:
    """The linux64 shared library of an extracted FMI 2.0 FMU."""
    return Path(unzip_dir) / "binaries" / NATIVE_PLATFORM / f"{model_identifier}.so"


def bind_signatures(lib: ctypes.CDLL, names, signatures: dict, addresses: bool = False) -> dict[str, ctypes._CFuncPtr]:
    """Functions of a loaded library typed from a table {name: (restype, argtypes)}, by name.

    addresses=True: every array argument is declared void* so that callers may pass the
    integer address of a preallocated buffer (the master's hot loop does, to skip ctypes'
    conversions).
    """
    out = {}
    for name in names:
        restype, argtypes = signatures[name]
        fn = getattr(lib, name)
        fn.restype = restype
        fn.argtypes = [c_void_p if addresses and hasattr(t, "contents") else t for t in argtypes]
        out[name] = fn
    return out


def bind(lib: ctypes.CDLL, names: tuple[str, ...], addresses: bool = False) -> dict[str, ctypes._CFuncPtr]:
    """Typed FMI 2.0 functions of a loaded library, by name (see bind_signatures)."""
    return bind_signatures(lib, names, _SIGNATURES, addresses)


class RawLibrary:
    """The shared library of an FMU with every function of a signature table typed (`lib.fmi2DoStep(...)`)."""

    SIGNATURES: dict = {}

    def __init__(self, library: Path | str):
        self.path = Path(library)
        self.lib = ctypes.CDLL(str(self.path))
        for name, fn in bind_signatures(self.lib, self.SIGNATURES, self.SIGNATURES).items():
            setattr(self, name, fn)

    @staticmethod
    def reals(values) -> ctypes.Array:
        return (c_double * len(values))(*values)


class RawFmu2(RawLibrary):
    """The shared library of an FMI 2.0 FMU with typed ctypes functions (`lib.fmi2DoStep(...)`)."""

    SIGNATURES = _SIGNATURES

    @staticmethod
    def vrs(values) -> ctypes.Array:
        return (c_uint * len(values))(*values)
