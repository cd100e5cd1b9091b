"""A MATLAB Level 5 MAT-file writer for the schedules: real double row vectors and one
text variable, uncompressed.

``scipy.io.savemat`` writes the same file, but importing ``scipy.io`` pulls in
``scipy.sparse`` and scipy's array-API layer: 0.18 s of a one-gait solve's 0.8 s
(measured with ``python -X importtime``).  The format is MathWorks' "MAT-File Format"
(Level 5): a 128-byte header, then one ``miMATRIX`` element per variable, each made of
sub-elements padded to 8 bytes.  ``tests/test_io.py`` reads the files back with
``scipy.io.loadmat``, bit for bit against ``savemat``'s.
"""

from __future__ import annotations

import struct
import time

import numpy as np

# data types and array classes of the format
MI_INT8, MI_INT32, MI_UINT32, MI_DOUBLE, MI_MATRIX, MI_UTF8 = 1, 5, 6, 9, 14, 16
MX_CHAR_CLASS, MX_DOUBLE_CLASS = 4, 6


def _element(mi_type: int, data: bytes) -> bytes:
    """A data element: its tag and data, padded to 8 bytes (the small format for <= 4)."""
    n = len(data)
    if n <= 4:  # small data element: size and type share the first four bytes
        return struct.pack("<HH", mi_type, n) + data.ljust(4, b"\0")
    return struct.pack("<II", mi_type, n) + data + b"\0" * (-n % 8)


def _matrix(name: str, mx_class: int, shape: tuple[int, int], real: bytes,
            real_type: int) -> bytes:
    body = (_element(MI_UINT32, struct.pack("<II", mx_class, 0))
            + _element(MI_INT32, struct.pack("<ii", *shape))
            + _element(MI_INT8, name.encode("ascii"))
            + _element(real_type, real))
    return struct.pack("<II", MI_MATRIX, len(body)) + body


def _row(n: int) -> tuple[int, int]:
    """Dimensions of a row of n: 1 x n, and 0 x 0 when empty (as savemat writes it)."""
    return (1, n) if n else (0, 0)


def _check_name(name: str) -> None:
    if not (name.isascii() and name.isidentifier() and len(name) <= 63):
        raise ValueError(f"{name!r} is not a MATLAB variable name (letters, digits, _; <= 63)")


def write_mat(fh, variables: dict) -> None:
    """Write ``variables`` to the binary file ``fh`` as a Level 5 MAT-file.

    Parameters
    ----------
    fh : binary file
    variables : dict
        Name -> value: a 1-D array of real numbers (written as a 1 x n double row vector,
        as ``savemat``'s default ``oned_as="row"``) or an ASCII ``str`` (a 1 x n char array,
        UTF-8 coded as ``savemat`` writes it); empty ones are 0 x 0, as ``savemat`` writes them.
        Names must be MATLAB variable names.
    """
    stamp = time.strftime("%a %b %d %H:%M:%S %Y", time.gmtime())
    text = f"MATLAB 5.0 MAT-file Platform: hexopt, Created on: {stamp} UTC"
    # 116 bytes of text, 8 of subsystem offset, version 0x0100, and 'IM' (little endian)
    fh.write(text.encode("ascii").ljust(116, b" ") + b"\0" * 8 + struct.pack("<H", 0x0100)
             + b"IM")
    for name, value in variables.items():
        _check_name(name)
        if isinstance(value, str):
            if not value.isascii():  # readers decode other characters differently
                raise ValueError(f"{name}: only ASCII text is written (JSON escapes the rest)")
            fh.write(_matrix(name, MX_CHAR_CLASS, _row(len(value)), value.encode("ascii"),
                             MI_UTF8))
        else:
            arr = np.asarray(value, dtype="<f8")
            if arr.ndim != 1:
                raise ValueError(f"{name}: a 1-D array is needed, got shape {arr.shape}")
            fh.write(_matrix(name, MX_DOUBLE_CLASS, _row(arr.size), arr.tobytes(), MI_DOUBLE))
