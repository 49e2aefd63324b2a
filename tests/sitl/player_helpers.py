"""Ground-station side of the player protocol, as the tests drive it (docs/protocol.md)."""

from __future__ import annotations

import hashlib
import struct

from manoeuvre_lib import load_catalogue, render_table
from sim_bridge.autopilot import CMD_ARM, CMD_LOAD, CMD_START, hash_prefix_words, table_path
import zlib

from telemetry.ftp import FtpClient

_CATALOGUE = None


def catalogue_table(manoeuvre_id: str) -> tuple[bytes, str]:
    """(file bytes, content_hash) of an approved catalogue manoeuvre at 100 Hz."""
    global _CATALOGUE
    if _CATALOGUE is None:
        _CATALOGUE = load_catalogue()
    entry = _CATALOGUE[manoeuvre_id]
    return render_table(entry.spec).to_file_bytes(), entry.spec.content_hash


def rewrite_rows(data: bytes, edit) -> bytes:
    """Apply ``edit(rows)`` (list of [t, s, a, r] floats) and recompute samples/table_sha256."""
    text = data.decode()
    head, _, body = text.partition("\nt_s,")
    lines = ("t_s," + body).splitlines()
    rows = [[float(x) for x in line.split(",")] for line in lines[1:]]
    rows = edit(rows)
    new_body = (lines[0] + "\n" + "\n".join(",".join(f"{v:.6f}" for v in r) for r in rows) + "\n").encode()
    meta = []
    for line in head.splitlines():
        if line.startswith("# table_sha256:"):
            line = f"# table_sha256: {hashlib.sha256(new_body).hexdigest()}"
        elif line.startswith("# samples:"):
            line = f"# samples: {len(rows)}"
        meta.append(line)
    return "\n".join(meta).encode() + b"\n" + new_body


def load_params(data: bytes, content_hash: str, slot: int = 0, *, crc: int | None = None) -> tuple[float, ...]:
    """LOAD/VERIFY p1..p7 for ``data`` (p1/p2 carry zlib.crc32 of the file)."""
    crc = zlib.crc32(data) & 0xFFFFFFFF if crc is None else crc
    return (crc >> 16, crc & 0xFFFF, *hash_prefix_words(content_hash), slot)


def upload_and_verify(gcs, ftp: FtpClient, data: bytes, content_hash: str, *, slot: int = 0,
                      crc: int | None = None):
    """Upload ``data`` to the slot path and send LOAD/VERIFY; return the COMMAND_ACK."""
    ftp.upload(table_path(slot), data)
    return gcs.command(CMD_LOAD, *load_params(data, content_hash, slot, crc=crc))


def arm_and_start(gcs):
    """ARM then START; return both acks."""
    return gcs.command(CMD_ARM, 1), gcs.command(CMD_START)


def table_rows(data: bytes):
    """Deflection rows of a table file as float32-rounded tuples (what DEBUG_FLOAT_ARRAY carries)."""
    body = data.decode().partition("\nt_s,")[2].splitlines()[1:]
    return [tuple(struct.unpack("<3f", struct.pack("<3f", *[float(x) for x in line.split(",")[1:]])))
            for line in body if line]
