"""The start-values file: parameter values bound into a copy of an FMU, which the FMU reads at instantiation.

`hfv-cosim export-ssp` writes one into resources/ of each of this project's FMUs it packs, so that every
importer runs them with the system's values, whether or not it applies the SSP's parameter bindings. The
Python FMUs read it through `controller/fmus/fmu_support.py`, the native ones in `plant_fmu/c/instance.c`.

One parameter a line, "NAME KIND VALUE"; '#' begins a comment (except in a str value):
- f64: the double's IEEE 754 bits as 16 hexadecimal digits (no locale, no rounding), then the decimal
  value for a reader;
- i32: a decimal integer; bool: true or false; str: the rest of the line.
The native FMUs take f64 and i32 only (they have no other parameters).
"""

from __future__ import annotations

import re
import struct

START_VALUES_FILE = "start_values.txt"  # in the FMU's resources/; plant_fmu/c/instance.h names the same


def format_start_values(values: dict[str, tuple[str, object]]) -> str:
    """The file for {name: (FMI 2 type name: Real, Integer, Boolean or String, value)}."""
    lines = ["# Start values bound by hfv-cosim export-ssp: this FMU reads them when it is instantiated."]
    for name, (kind, value) in values.items():
        if kind == "Real":
            bits = struct.unpack("<Q", struct.pack("<d", float(value)))[0]
            lines.append(f"{name} f64 {bits:016x} {float(value)!r}")
        elif kind == "Integer":
            lines.append(f"{name} i32 {int(value)}")
        elif kind == "Boolean":
            lines.append(f"{name} bool {'true' if value else 'false'}")
        elif kind == "String":
            if "\n" in str(value) or "\r" in str(value):
                raise ValueError(f"{name}: a string start value must be one line")
            lines.append(f"{name} str {value}")
        else:
            raise ValueError(f"{name}: no start value of type {kind}")
    return "\n".join(lines) + "\n"


def parse_start_values(text: str) -> dict[str, object]:
    """{name: value} of a start-values file's text."""
    values: dict[str, object] = {}
    for number, raw in enumerate(text.split("\n"), 1):
        raw = raw.removesuffix("\r")
        if not raw.strip() or raw.lstrip().startswith("#"):
            continue
        line = re.match(r"\s*(\S+)[ \t]+(\S+)(?:[ \t](.*))?$", raw)
        if not line or (line[3] is None and line[2] != "str"):
            raise ValueError(f"{START_VALUES_FILE} line {number}: expected NAME KIND VALUE")
        name, kind, value = line[1], line[2], line[3] or ""
        if kind != "str":  # a string is the rest of the line after one space, '#' and all
            words = value.split("#", 1)[0].split()
            value = words[0] if words else ""
        try:
            if kind == "f64":
                if not re.fullmatch(r"[0-9A-Fa-f]{16}", value):
                    raise ValueError(value)
                values[name] = struct.unpack("<d", struct.pack("<Q", int(value, 16)))[0]
            elif kind == "i32":
                if not re.fullmatch(r"[-+]?[0-9]+", value) or not -2**31 <= int(value) < 2**31:
                    raise ValueError(value)
                values[name] = int(value)
            elif kind == "bool":
                values[name] = {"true": True, "false": False}[value]
            elif kind == "str":
                values[name] = value
            else:
                raise ValueError(kind)
        except (KeyError, ValueError):
            raise ValueError(f"{START_VALUES_FILE} line {number}: {kind} {value} is not a value of {name}") from None
    return values
