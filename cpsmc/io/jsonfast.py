"""Compiled encoding of log rows as MCAP message records with JSON payloads.

Formatting floats is the cost of logging; here numba writes each payload
``{"name":value,...}`` (values with 10 significant digits in exponent
notation, ``null`` for NaN and inf) and its MCAP Message record header
straight into one byte buffer, so a whole segment becomes one ``write``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

DIGITS = 10  # significant digits of every logged value


@njit(cache=True, nogil=True)
def _put_uint(buf, pos, value, width):
    for i in range(width - 1, -1, -1):
        buf[pos + i] = 48 + value % 10
        value //= 10
    return pos + width


@njit(cache=True, nogil=True)
def _put_float(buf, pos, v):
    if not math.isfinite(v):
        for ch in (110, 117, 108, 108):  # null
            buf[pos] = ch
            pos += 1
        return pos
    if v == 0.0:
        buf[pos] = 48
        return pos + 1
    if v < 0:
        buf[pos] = 45
        pos += 1
        v = -v
    e = int(math.floor(math.log10(v)))
    if e < -280:  # scale in two steps: 10**(9 - e) alone would overflow
        mant = int(round((v * 1e200) * 10.0 ** (DIGITS - 1 - e - 200)))
    else:
        mant = int(round(v * 10.0 ** (DIGITS - 1 - e)))
    if mant >= 10 ** DIGITS:  # rounding carried into a new digit
        mant //= 10
        e += 1
    elif mant < 10 ** (DIGITS - 1):
        mant *= 10
        e -= 1
    lead = mant // 10 ** (DIGITS - 1)
    buf[pos] = 48 + lead
    buf[pos + 1] = 46  # '.'
    pos = _put_uint(buf, pos + 2, mant - lead * 10 ** (DIGITS - 1), DIGITS - 1)
    buf[pos] = 101  # 'e'
    pos += 1
    if e < 0:
        buf[pos] = 45
        pos += 1
        e = -e
    return _put_uint(buf, pos, e, 3 if e >= 100 else (2 if e >= 10 else 1))


@njit(cache=True, nogil=True)
def _put_le(buf, pos, value, nbytes):
    for i in range(nbytes):
        buf[pos + i] = (value >> (8 * i)) & 0xFF
    return pos + nbytes


@njit(cache=True, nogil=True)
def encode_records(values, keys, key_offsets, log_times, channel_id, seq0, buf, offsets):
    """MCAP Message records (opcode 0x05) for each row of ``values``.

    keys/key_offsets: the bytes ``"name":`` of every field, concatenated.
    Writes into ``buf``; ``offsets[i]`` is where record i starts. Returns the
    bytes written.
    """
    pos = 0
    nfields = values.shape[1]
    for r in range(values.shape[0]):
        start = pos
        offsets[r] = start
        pos += 31  # header, filled in below once the payload length is known
        buf[pos] = 123  # '{'
        pos += 1
        for f in range(nfields):
            if f > 0:
                buf[pos] = 44  # ','
                pos += 1
            for j in range(key_offsets[f], key_offsets[f + 1]):
                buf[pos] = keys[j]
                pos += 1
            pos = _put_float(buf, pos, values[r, f])
        buf[pos] = 125  # '}'
        pos += 1
        length = pos - start - 9
        h = start
        buf[h] = 5
        h = _put_le(buf, h + 1, length, 8)
        h = _put_le(buf, h, channel_id, 2)
        h = _put_le(buf, h, seq0 + r, 4)
        h = _put_le(buf, h, log_times[r], 8)
        _put_le(buf, h, log_times[r], 8)
    return pos


def key_table(names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The ``"name":`` prefixes of the fields, for :func:`encode_records`."""
    parts = [f'"{n}":'.encode() for n in names]
    offsets = np.cumsum([0] + [len(p) for p in parts]).astype(np.int64)
    return np.frombuffer(b"".join(parts), dtype=np.uint8).copy(), offsets


def max_record_bytes(names: list[str]) -> int:
    """Upper bound of one record's size (header + payload)."""
    return 31 + 2 + sum(len(n) + 3 for n in names) + len(names) * (DIGITS + 8)
