"""The MAVLink 2 signing key of a deployment, from the text the `signing` section points at.

No pymavlink and no SITL here: the ground station derives the 32-byte key itself (the hardware
path never imports `sitl`), and hands the bytes to whoever signs (its links, or the SITL's spec).
"""
from __future__ import annotations

import hashlib


def signing_key_from_text(text: str) -> bytes:
    """32-byte key from 64 hex digits, else SHA-256 of the passphrase (MAVProxy's `signing setup`)."""
    t = text.strip()
    if len(t) == 64:
        try:
            return bytes.fromhex(t)
        except ValueError:
            pass
    return hashlib.sha256(t.encode()).digest()
