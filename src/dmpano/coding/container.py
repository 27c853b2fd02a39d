"""The ``.dmpv`` container: a small header, a table of sections, then the sections.

Layout (all integers little-endian; see docs/dmpv.md)::

    0   4 bytes  magic b"DMPV"
    4   u16      format version (:data:`VERSION`)
    6   u16      flags (0)
    8   u32      length T of the table
    12  T bytes  the table: zlib-compressed UTF-8 JSON, a list of
                 {"name", "codec", "offset", "length", "crc32"} (offset from byte 12 + T)
    12 + T ...   the sections' bytes, in table order

Every section carries its CRC-32, so a damaged or cut file is named as such instead of
decoding into garbage.
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

from dmpano.errors import InputError

MAGIC = b"DMPV"
#: the version written; 2 added the cylinder's own ``focal_px`` to the header (a panorama
#: finer than the frames). Versions 1 and 2 are read.
VERSION = 2
READS = (1, 2)
_HEAD = struct.Struct("<4sHHI")
_FIX = "encode it again with `dmpano encode`"


@dataclass(frozen=True)
class Section:
    """One section: its name, how its bytes are coded, and the bytes."""

    name: str
    codec: str
    data: bytes


def pack(sections: list[Section]) -> bytes:
    """The whole ``.dmpv`` file of ``sections``."""
    table, offset = [], 0
    for s in sections:
        table.append(
            {
                "name": s.name,
                "codec": s.codec,
                "offset": offset,
                "length": len(s.data),
                "crc32": zlib.crc32(s.data),
            }
        )
        offset += len(s.data)
    toc = zlib.compress(json.dumps(table, separators=(",", ":")).encode("utf-8"), 9)
    return _HEAD.pack(MAGIC, VERSION, 0, len(toc)) + toc + b"".join(s.data for s in sections)


def unpack(data: bytes, name: str | Path = "input") -> dict[str, Section]:
    """The sections of a ``.dmpv`` file's bytes, by name.

    Raises
    ------
    InputError
        One line naming the problem (not a .dmpv file, a newer version, truncated, a
        damaged section) and the fix.
    """
    if len(data) < _HEAD.size or data[:4] != MAGIC:
        raise InputError(f"{name}: not a .dmpv file (it does not start with DMPV); {_FIX}")
    _, version, _, toc_len = _HEAD.unpack_from(data)
    if version not in READS:
        newer = "newer than" if version > VERSION else "not"
        raise InputError(
            f"{name}: .dmpv version {version} is {newer} what this dmpano reads "
            f"({', '.join(map(str, READS))}); "
            "decode it with the dmpano that wrote it"
        )
    start = _HEAD.size + toc_len
    if len(data) < start:
        raise InputError(f"{name}: truncated (the table of sections is cut off); {_FIX}")
    try:
        table = json.loads(zlib.decompress(data[_HEAD.size : start]).decode("utf-8"))
        entries = [
            (str(e["name"]), str(e["codec"]), int(e["offset"]), int(e["length"]), int(e["crc32"]))
            for e in table
        ]
    except (zlib.error, UnicodeDecodeError, ValueError, TypeError, KeyError) as exc:
        raise InputError(f"{name}: the table of sections is damaged ({exc}); {_FIX}") from None
    out = {}
    for sec, codec, offset, length, crc in entries:
        a, b = start + offset, start + offset + length
        if offset < 0 or length < 0 or b > len(data):
            raise InputError(
                f"{name}: truncated (section {sec!r} ends at byte {b} of {len(data)}); {_FIX}"
            )
        chunk = data[a:b]
        if zlib.crc32(chunk) != crc:
            raise InputError(f"{name}: section {sec!r} is damaged (CRC mismatch); {_FIX}")
        out[sec] = Section(sec, codec, chunk)
    return out
