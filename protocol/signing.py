"""MAVLink 2 message signing, both sides: sign frames, check frames, keep the timestamps.

Written from the MAVLink signing spec (https://mavlink.io/en/guide/message_signing.html):

- A signed frame has incompatibility flag 0x01 and 13 more bytes after the CRC: ``link_id``
  (u8), ``timestamp`` (u48, little endian, 10 µs units since 2015-01-01 00:00 UTC) and the
  signature, the first 6 bytes of ``SHA-256(secret_key + header + payload + CRC + link_id +
  timestamp)``. The CRC covers the header with the flag set.
- A sender's timestamp increases by at least one per frame; we also keep it at or above our
  clock, so that a new stream is never "more than a minute old" for the receiver.
- A receiver accepts a signed frame when the signature matches and, for its stream
  ``(link_id, sysid, compid)``, the timestamp is newer than the last accepted one; a stream
  seen for the first time must not be more than one minute (6,000,000 units) behind the
  receiver's own timestamp. After a good frame the receiver's timestamp becomes the frame's if
  that is later. The stream table only changes for frames whose signature matched (pymavlink
  2.4.50 records the timestamp before checking the signature, so one forged frame with a huge
  timestamp could lock a stream out; we do not), and it is bounded.

Unsigned frames are the caller's decision: the ground station and the SITL refuse them once
signing is on, except :data:`UNSIGNED_ALLOWED` (RADIO_STATUS, which radios insert unsigned, as
ArduPilot allows).

Keys: 32 bytes. A key file holds them as 64 hexadecimal characters (one line, ``#`` comments
allowed); :func:`load_key_file` refuses a file that others can read. The key is never printed:
:func:`key_fingerprint` names it in logs and the audit log.

Examples
--------
>>> key = bytes(range(32))
>>> ground, vehicle = MessageSigning(key, link_id=1), MessageSigning(key)
>>> from protocol.mavlink import mavlink, new_codec
>>> frame = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(new_codec(255, 190)))
>>> signed = ground.sign(frame)
>>> len(signed) - len(frame), vehicle.check(signed), vehicle.check(signed)
(13, 'ok', 'replay')
>>> MessageSigning(bytes(32)).check(signed), vehicle.check(frame)
('bad_signature', 'unsigned')
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import struct
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

from protocol.mavlink import mavlink

__all__ = [
    "MessageSigning", "SigningKeyError", "OK", "UNSIGNED", "BAD_SIGNATURE", "REPLAY", "STALE", "UNSIGNED_ALLOWED",
    "MAVLINK_EPOCH_UNIX_S", "signing_timestamp", "frame_is_signed", "frame_msg_id", "frame_source",
    "load_key_file", "write_key_file", "generate_key", "key_fingerprint", "KEY_BYTES", "SIGNATURE_BLOCK_BYTES",
]

#: 2015-01-01 00:00:00 UTC, the origin of signing timestamps (s since the Unix epoch).
MAVLINK_EPOCH_UNIX_S = 1420070400
KEY_BYTES = 32
SIGNATURE_BLOCK_BYTES = 13
#: A new stream may be this far behind our timestamp (one minute in 10 µs units).
NEW_STREAM_WINDOW = 6_000_000
#: Message ids accepted unsigned while signing is on (a radio's own RADIO_STATUS).
UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
_MAX_STREAMS = 256

#: Verdicts of :meth:`MessageSigning.check`.
OK, UNSIGNED, BAD_SIGNATURE, REPLAY, STALE = "ok", "unsigned", "bad_signature", "replay", "stale"

_FLAG_SIGNED = 0x01
_TIMESTAMP = struct.Struct("<Q")
_crc16 = getattr(mavlink, "mcrf4xx", None)


class SigningKeyError(ValueError):
    """A key or key file that cannot be used (names the file and what is wrong)."""


def signing_timestamp(unix_ns: int) -> int:
    """A signing timestamp (10 µs units since 2015-01-01 UTC) from UTC nanoseconds."""
    return max(0, unix_ns // 10_000 - MAVLINK_EPOCH_UNIX_S * 100_000)


def frame_is_signed(frame: bytes | bytearray) -> bool:
    """True for a MAVLink 2 frame with the signed flag and room for its signature block."""
    return len(frame) >= 12 + SIGNATURE_BLOCK_BYTES and frame[0] == 0xFD and bool(frame[2] & _FLAG_SIGNED)


def frame_msg_id(frame: bytes | bytearray) -> int:
    """The message id in a MAVLink 1 or 2 frame header."""
    if frame[0] == 0xFD:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    return frame[5]


def frame_source(frame: bytes | bytearray) -> tuple[int, int]:
    """``(sysid, compid)`` of a MAVLink 1 or 2 frame."""
    return (frame[5], frame[6]) if frame[0] == 0xFD else (frame[3], frame[4])


def _x25(data: bytes) -> int:
    if _crc16 is not None:
        return _crc16(data, 0xFFFF)
    crc = mavlink.x25crc(data)  # pragma: no cover - pymavlink without its C CRC
    return crc.crc


class MessageSigning:
    """The signing state of one link end: our key, our timestamp, the streams we accepted.

    Parameters
    ----------
    key : bytes
        The 32-byte secret key.
    link_id : int
        Our link id (0..255) in the frames we sign.
    clock_ns : callable
        UTC nanoseconds (default ``time.time_ns``); our timestamp never falls behind it.
    initial_timestamp : int
        A timestamp (signing units) to start from, e.g. SETUP_SIGNING's ``initial_timestamp``.

    Thread-safe: one end may sign on several threads while another checks.
    """

    def __init__(self, key: bytes, *, link_id: int = 0, clock_ns: Callable[[], int] = time.time_ns,
                 initial_timestamp: int = 0) -> None:
        key = bytes(key)
        if len(key) != KEY_BYTES:
            raise SigningKeyError(f"a signing key is {KEY_BYTES} bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise SigningKeyError(f"link_id {link_id} outside 0..255")
        self._key = key
        self.link_id = link_id
        self._clock_ns = clock_ns
        self._timestamp = max(int(initial_timestamp), signing_timestamp(clock_ns()))
        self._streams: OrderedDict[tuple[int, int, int], int] = OrderedDict()
        self._lock = threading.Lock()
        self.fingerprint = key_fingerprint(key)

    def __repr__(self) -> str:  # never the key itself
        return f"MessageSigning(key {self.fingerprint}, link_id={self.link_id})"

    @property
    def timestamp(self) -> int:
        """Our current timestamp (signing units)."""
        return self._timestamp

    def sign(self, frame: bytes | bytearray) -> bytes:
        """Return ``frame`` (a MAVLink 2 frame, signed or not) signed with our key and timestamp.

        Raises ``ValueError`` for a MAVLink 1 frame (MAVLink 1 has no signing).
        """
        if not frame or frame[0] != 0xFD or len(frame) < 12:
            raise ValueError("only MAVLink 2 frames can be signed")
        end = 12 + frame[1]  # header (10) + payload + CRC (2)
        if len(frame) < end:
            raise ValueError("truncated MAVLink 2 frame")
        msg_id = frame_msg_id(frame)
        msgtype = mavlink.mavlink_map.get(msg_id)
        if msgtype is None:
            raise ValueError(f"message id {msg_id} is not in the dialect: cannot compute its CRC")
        body = bytearray(frame[:end - 2])
        body[2] |= _FLAG_SIGNED
        crc = _x25(bytes(body[1:]) + bytes((msgtype.crc_extra,)))
        body += struct.pack("<H", crc)
        with self._lock:
            now = signing_timestamp(self._clock_ns())
            self._timestamp = timestamp = max(self._timestamp + 1, now)
        body.append(self.link_id)
        body += _TIMESTAMP.pack(timestamp)[:6]
        body += hashlib.sha256(self._key + bytes(body)).digest()[:6]
        return bytes(body)

    def check(self, frame: bytes | bytearray) -> str:
        """Judge a received frame: :data:`OK`, :data:`UNSIGNED`, :data:`BAD_SIGNATURE`,
        :data:`REPLAY` (not newer than its stream's last) or :data:`STALE` (a new stream more
        than a minute behind us). Only an ``OK`` frame changes the state."""
        if not frame_is_signed(frame):
            return UNSIGNED
        data = bytes(frame)
        expected = hashlib.sha256(self._key + data[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, data[-6:]):
            return BAD_SIGNATURE
        link_id = data[-13]
        timestamp = int.from_bytes(data[-12:-6], "little")
        stream = (link_id, *frame_source(data))
        with self._lock:
            last = self._streams.get(stream)
            if last is not None:
                if timestamp <= last:
                    return REPLAY
            else:
                local = max(self._timestamp, signing_timestamp(self._clock_ns()))
                if timestamp + NEW_STREAM_WINDOW < local:
                    return STALE
            self._streams[stream] = timestamp
            self._streams.move_to_end(stream)
            while len(self._streams) > _MAX_STREAMS:
                self._streams.popitem(last=False)
            if timestamp > self._timestamp:
                self._timestamp = timestamp
        return OK


# ---------------------------------------------------------------------------- key files
def generate_key() -> bytes:
    """32 random bytes from the operating system's generator."""
    return secrets.token_bytes(KEY_BYTES)


def key_fingerprint(key: bytes) -> str:
    """A short public name of ``key`` for logs (a hash prefix; the key cannot be recovered)."""
    return "sha256:" + hashlib.sha256(b"hapgs signing key\0" + bytes(key)).hexdigest()[:16]


def write_key_file(path: str | Path, key: bytes) -> Path:
    """Create ``path`` (mode 0600, refusing to overwrite) holding ``key`` as hex."""
    path = Path(path)
    if len(key) != KEY_BYTES:
        raise SigningKeyError(f"a signing key is {KEY_BYTES} bytes, got {len(key)}")
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise SigningKeyError(f"key file {path} exists: not overwritten") from None
    except OSError as exc:
        raise SigningKeyError(f"key file {path}: {exc.strerror or exc}") from exc
    with os.fdopen(fd, "w", encoding="ascii") as out:
        out.write("# hapgs MAVLink 2 signing key: keep it secret, keep it out of the repository\n")
        out.write(key.hex() + "\n")
    return path


def load_key_file(path: str | Path) -> bytes:
    """Read a key file: 64 hexadecimal characters; refused if group or others may read it."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise SigningKeyError(f"key file {path} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningKeyError(f"key file {path} cannot be read: {exc}") from exc
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SigningKeyError(f"key file {path} is readable by others (mode {stat.S_IMODE(mode):04o}); "
                              f"run: chmod 600 {path}")
    lines = [line.strip() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    if len(lines) != 1 or len(lines[0]) != 2 * KEY_BYTES:
        raise SigningKeyError(f"key file {path}: expected one line of {2 * KEY_BYTES} hexadecimal characters")
    try:
        return bytes.fromhex(lines[0])
    except ValueError:
        raise SigningKeyError(f"key file {path}: expected one line of {2 * KEY_BYTES} hexadecimal characters") from None
