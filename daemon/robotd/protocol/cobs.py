"""Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999), pure.

Written by hand: it is ~30 lines, the firmware needs the same algorithm in C anyway, and mirroring
it line for line keeps both implementations easy to compare; no dependency is worth that little.
"""

from __future__ import annotations


class CobsError(ValueError):
    """The input is not a valid COBS encoding (a code byte runs past the end, or a zero inside)."""


def cobs_encode(data: bytes) -> bytes:
    """Encode ``data`` so the result contains no 0x00; the 0x00 delimiter is NOT appended."""
    out = bytearray()
    # Block by block (the runs between zeros), not byte by byte: a block of n bytes is
    # code n+1 and its bytes; a run of 254 non-zero bytes is a full block, code 0xFF, with no
    # zero after it.
    for run in bytes(data).split(b"\x00"):
        while len(run) >= 254:
            out.append(0xFF)
            out += run[:254]
            run = run[254:]
        out.append(len(run) + 1)
        out += run
    return bytes(out)


def cobs_decode(encoded: bytes) -> bytes:
    """Decode one COBS block sequence (without its 0x00 delimiter); raise CobsError if invalid."""
    zero = encoded.find(0)  # one scan for the whole frame, not one per block
    if zero >= 0:
        raise CobsError(f"zero byte at offset {zero} inside an encoded frame")
    out = bytearray()
    i = 0
    n = len(encoded)
    while i < n:
        code = encoded[i]
        end = i + code
        if end > n:
            raise CobsError(f"code byte {code} at offset {i} runs past the end ({n} bytes)")
        out += encoded[i + 1 : end]
        i = end
        # A code < 0xFF stands for its data plus one zero, except after the last block.
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)
