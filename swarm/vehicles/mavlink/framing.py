"""MAVLink frames out of bytes that may hold junk: one datagram at a time, or a serial stream.

pymavlink's own parser keeps a half-frame across reads: a junk datagram that begins a MAVLink 2 frame
with a long (lying) length makes it take the next real datagrams as that frame's body; their CRC fails
and the whole span is dropped as one BAD_DATA, real frames included.  Here a frame never survives the
bytes it came in (`parse_datagram`: a UDP datagram on its own), and a candidate frame that fails (short,
bad CRC, bad signature, unknown message id, unknown incompat flags) costs one byte: the scan resumes at
the byte after its start marker, so a valid frame behind a corrupt run is found however long the run
claimed to be.  `StreamFramer` does the same over a byte stream (serial): a corrupt run delays the next
valid frame only until enough bytes have arrived to prove the run's claimed frame wrong (at most one
maximal frame, 280 bytes), never past it.

Decoding itself (CRC with crc_extra, the signature check, the payload) is pymavlink's ``MAVLink.decode``.
"""
from __future__ import annotations

from typing import Any

V1, V2 = 0xFE, 0xFD
_SIGNED = 0x01
_SIG_LEN = 13
MAX_FRAME = 10 + 255 + 2 + _SIG_LEN  # the longest MAVLink 2 frame (280 bytes)


def _frame_length(data, i: int, n: int) -> int:
    """The length the header at data[i] claims (0: not enough bytes to know)."""
    if data[i] == V2:
        if n - i < 3:
            return 0
        return 10 + data[i + 1] + 2 + (_SIG_LEN if data[i + 2] & _SIGNED else 0)
    if n - i < 2:
        return 0
    return 6 + data[i + 1] + 2


def _decode(mav: Any, frame: bytearray):
    """A message, or None when the candidate is not a valid frame."""
    if frame[0] == V2 and frame[2] & ~_SIGNED:
        return None  # incompat flags this implementation does not know
    try:
        msg = mav.decode(frame)
    except Exception:  # noqa: BLE001 - MAVError, struct errors: not a frame
        return None
    if msg.get_msgId() < 0:  # MAVLink_unknown: decode checks no CRC for ids it does not know
        return None
    return msg


def scan(mav: Any, data, final: bool) -> tuple[list, int, int]:
    """Frames in ``data``: (messages, bytes consumed, junk bytes skipped).  With ``final`` (a datagram)
    every byte is consumed; otherwise (a stream) a candidate that may still complete stays unconsumed."""
    out: list = []
    n = len(data)
    i = junk = 0
    while i < n:
        b = data[i]
        if b != V2 and b != V1:
            i += 1
            junk += 1
            continue
        length = _frame_length(data, i, n)
        if length == 0 or i + length > n:
            if not final:
                break  # wait for more bytes
            i += 1
            junk += 1
            continue
        msg = _decode(mav, bytearray(data[i:i + length]))
        if msg is None:
            i += 1
            junk += 1
            continue
        out.append(msg)
        i += length
    return out, i, junk


def parse_datagram(mav: Any, data: bytes) -> tuple[list, int]:
    """Every valid frame of one datagram and the number of junk bytes skipped; ``mav`` (a pymavlink
    ``MAVLink``) decodes, and its buffer is left empty: nothing of this datagram reaches the next one."""
    n = len(data)
    if n >= 8 and data[0] in (V2, V1) and _frame_length(data, 0, n) == n:  # the common case: one frame
        msg = _decode(mav, bytearray(data))
        if msg is not None:
            _count(mav, n, 1)
            return [msg], 0
    msgs, _, junk = scan(mav, data, True)
    _count(mav, n, len(msgs))
    return msgs, junk


def _count(mav: Any, nbytes: int, nmsgs: int) -> None:
    mav.total_bytes_received += nbytes
    mav.total_packets_received += nmsgs


class StreamFramer:
    """A byte stream's frames (serial): keeps only an incomplete candidate between reads."""

    def __init__(self, mav: Any):
        self.mav = mav
        self.pending = bytearray()
        self.junk = 0

    def feed(self, data: bytes) -> list:
        buf = self.pending
        buf.extend(data)
        msgs, used, junk = scan(self.mav, buf, False)
        del buf[:used]
        self.junk += junk
        _count(self.mav, len(data), len(msgs))
        return msgs
