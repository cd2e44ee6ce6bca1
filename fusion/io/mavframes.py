"""MAVLink v1/v2 frames found and checked in a byte buffer, payloads decoded in bulk.

A telemetry log or a UDP datagram is a run of frames (after an 8-byte big-endian time stamp
each, in a ``.tlog``). :func:`scan` walks the buffer once (numba): at a start byte (0xFE v1,
0xFD v2) whose frame fits and whose X.25 checksum (with the message's ``CRC_EXTRA``, MAVLink
spec "Packet serialization") is right, it records the frame and jumps past it (and past the
next time stamp, in a ``.tlog``); anywhere else it moves one byte on, so junk, cut frames and
unknown messages are skipped and counted. :func:`payloads` then turns the frames of one
message id into a numpy structured array with the message's own field names (the v2 wire
format drops trailing zero bytes: they are restored), with no Python per frame.
"""
from __future__ import annotations

import struct

import numpy as np
from fusion.jitcache import njit

MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
SIGNED = 0x01                       #: v2 incompat flag: a 13-byte signature follows the checksum


@njit(cache=True)
def _x25(buf, i0, i1, extra):
    """X.25 (CRC-16/MCRF4XX) of ``buf[i0:i1]`` then the byte ``extra``."""
    crc = 0xFFFF
    for i in range(i0, i1 + 1):
        b = buf[i] if i < i1 else extra
        tmp = (b ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


@njit(cache=True)
def _scan(buf, crc_extra, tlog, limit):
    """Frames starting before ``limit``; also returns where the scan stopped."""
    n = len(buf)
    off = np.empty(n // 8 + 1, np.int64)        # payload offset
    ln = np.empty(n // 8 + 1, np.int64)         # payload length on the wire
    mid = np.empty(n // 8 + 1, np.int64)        # message id
    m = 0
    skipped = 0
    i = 8 if tlog else 0
    while i < min(n, limit):
        c = buf[i]
        if c == MAGIC_V2 and i + 12 <= n:
            plen = buf[i + 1]
            msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            end = i + 10 + plen + 2 + (13 if (buf[i + 2] & SIGNED) else 0)
            if end <= n and msgid < len(crc_extra) and crc_extra[msgid] >= 0:
                crc = buf[i + 10 + plen] | (buf[i + 11 + plen] << 8)
                if _x25(buf, i + 1, i + 10 + plen, crc_extra[msgid]) == crc:
                    off[m], ln[m], mid[m] = i + 10, plen, msgid
                    m += 1
                    i = end + (8 if tlog else 0)
                    continue
        elif c == MAGIC_V1 and i + 8 <= n:
            plen = buf[i + 1]
            msgid = buf[i + 5]
            end = i + 6 + plen + 2
            if end <= n and crc_extra[msgid] >= 0:
                crc = buf[i + 6 + plen] | (buf[i + 7 + plen] << 8)
                if _x25(buf, i + 1, i + 6 + plen, crc_extra[msgid]) == crc:
                    off[m], ln[m], mid[m] = i + 6, plen, msgid
                    m += 1
                    i = end + (8 if tlog else 0)
                    continue
        skipped += 1
        i += 1
    return off[:m], ln[:m], mid[:m], skipped, i


@njit(cache=True)
def _gather(buf, off, ln, size):
    out = np.zeros((len(off), size), np.uint8)
    for j in range(len(off)):
        k = min(ln[j], size)
        out[j, :k] = buf[off[j]:off[j] + k]
    return out


_CRC_EXTRA = None
_DTYPES: dict = {}


def _crc_table():
    global _CRC_EXTRA
    if _CRC_EXTRA is None:
        from pymavlink.dialects.v20 import common
        ids = list(common.mavlink_map)
        tab = np.full(max(ids) + 1, -1, np.int64)
        for k, cls in common.mavlink_map.items():
            tab[k] = cls.crc_extra
        _CRC_EXTRA = tab
    return _CRC_EXTRA


def message_dtype(name: str) -> tuple[int, np.dtype]:
    """``(message id, numpy dtype of its wire payload)`` of a common-dialect message (scalar
    fields only, which is all of the IMU and GNSS messages)."""
    if name not in _DTYPES:
        from pymavlink.dialects.v20 import common
        cls = getattr(common, f"MAVLink_{name.lower()}_message")
        codes = cls.unpacker.format.lstrip("<")
        if len(codes) != len(cls.ordered_fieldnames) or any(cls.array_lengths):
            raise ValueError(f"{name}: array fields are not supported")
        np_code = {"Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1", "b": "i1",
                   "f": "<f4", "d": "<f8"}
        dt = np.dtype([(f, np_code[c]) for f, c in zip(cls.ordered_fieldnames, codes)])
        assert dt.itemsize == struct.calcsize(cls.unpacker.format)
        _DTYPES[name] = (cls.id, dt)
    return _DTYPES[name]


MAX_FRAME = 10 + 255 + 2 + 13 + 8      #: longest v2 frame with signature and tlog stamp [bytes]


def scan(data, tlog: bool = False, final: bool = True):
    """Frames in ``data``: ``(buffer, payload offsets, wire lengths, message ids, skipped
    bytes, stop)``. With ``final=False`` (a block of a longer stream) frames starting in the
    last :data:`MAX_FRAME` bytes are left: the next block starts at ``stop``."""
    buf = np.frombuffer(data, np.uint8)
    limit = len(buf) if final else max(len(buf) - MAX_FRAME, 0)
    off, ln, mid, skipped, stop = _scan(buf, _crc_table(), bool(tlog), limit)
    return buf, off, ln, mid, int(skipped), int(stop)


def payloads(frames, name: str) -> np.ndarray:
    """The frames of message ``name`` (from :func:`scan`) as a structured array."""
    buf, off, ln, mid = frames[:4]
    msgid, dt = message_dtype(name)
    sel = mid == msgid
    return _gather(buf, off[sel], ln[sel], dt.itemsize).view(dt).ravel()
