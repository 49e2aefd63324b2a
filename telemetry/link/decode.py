"""Decode one whole MAVLink frame faster than pymavlink, into exactly pymavlink's message objects.

Why: the telemetry link receives one frame per UDP datagram and used to call pymavlink's
``MAVLink.decode(bytearray(frame))`` for each. That call re-derives per-message facts on every
frame (field reordering, array slicing, ``sum(lengths)``), slices the buffer several times and
builds the CRC input by copying; it was the largest single cost in the ingest budget.
:class:`FrameDecoder` caches those facts once per message id and parses the header by index.

Guarantee: for every input ``FrameDecoder(codec).decode(frame)`` returns an object
indistinguishable from ``codec.decode(bytearray(frame))`` -- same class, equal ``__dict__``
(``_header`` a ``MAVLink_header`` with equal ``__dict__``, ``_msgbuf`` a fresh ``bytearray``,
``_payload`` sliced exactly as pymavlink slices it, ``_crc``, ``_signed``, ``_link_id``),
strings terminated and decoded by the message class's own constructor, arrays as lists,
truncated MAVLink 2 payloads zero-extended, over-long payloads cut to the message size -- or
raises :class:`MAVError` where pymavlink raises it, with pymavlink's text (a CRC mismatch says
"CRC"). Only the common case is handled here: MAVLink 1 or 2, signed or not, a message id of
the codec's dialect, the length byte matching the frame, and no signing set up on the codec
(a signed frame then decodes as pymavlink decodes it without a key: the signature is not
checked, ``_signed`` is False and ``codec.signing.sig_count`` counts it; the link checks
signatures itself, with :mod:`protocol.signing`, before decoding). Everything else (unknown
ids, inconsistent lengths, unknown incompat flags, bad magic, a codec with a secret key,
``MAVLINK_IGNORE_CRC`` with a bad CRC) is handed to ``codec.decode`` itself, so its result and
its side effects (signing counters, stream timestamps) are pymavlink's own.

Per-message facts are cached the first time an id is seen; the dialect's ``mavlink_map`` is
not expected to change afterwards.
"""

from __future__ import annotations

import sys
from typing import Any, Callable

import fastcrc

__all__ = ["FrameDecoder"]

_MARKER_V1 = 0xFE
_MARKER_V2 = 0xFD
_FLAG_SIGNED = 0x01
_CRC_INIT = 0xFFFF
# zero runs by length, shared by all message types, so padding a truncated payload is one concatenation
_ZEROS = tuple(bytes(n) for n in range(256))


class _Spec:
    """What decoding one message id needs, computed once: see :func:`_build_spec`."""

    __slots__ = ("build", "crc_extra", "size", "source")

    def __init__(self, build: Callable[[Any, int], Any], crc_extra: bytes, size: int, source: str) -> None:
        self.build = build  # (buffer, offset) -> message, unpacks ``size`` bytes at ``offset``
        self.crc_extra = crc_extra  # the one CRC_EXTRA byte appended to the checksummed bytes
        self.size = size  # payload bytes the message's struct unpacks
        self.source = source  # the generated ``build`` function, kept for debugging


def _argument_expressions(msgtype: type) -> list[str]:
    """Python expressions over the unpacked tuple ``t`` giving the constructor's arguments.

    This is pymavlink's ``MAVLink.decode`` reordering and string termination, evaluated once
    per message type: the types of the unpacked items (bytes for ``s``/``c`` formats) depend
    only on the struct format, so unpacking an all-zero payload tells which items are bytes.
    """
    order_map = msgtype.orders
    len_map = msgtype.lengths
    sample = msgtype.unpacker.unpack(bytes(msgtype.unpacker.size))
    items: list[tuple[str, bool]] = []  # (expression, is bytes)
    if sum(len_map) == len(len_map):
        # no arrays: the unpacked items are the wire-ordered fields
        for i in range(len(sample)):
            items.append((f"t[{order_map[i]}]", isinstance(sample[order_map[i]], bytes)))
    else:
        for order in order_map:
            length = len_map[order]
            tip = sum(len_map[:order])
            if length == 1 or isinstance(sample[tip], bytes):
                items.append((f"t[{tip}]", isinstance(sample[tip], bytes)))
            else:
                items.append((f"_list(t[{tip}:{tip + length}])", False))
    return [f"{expr}.rstrip(b'\\x00')" if is_bytes else expr for expr, is_bytes in items]


def _build_spec(msgtype: type, error: type) -> _Spec:
    """Compile the unpack-reorder-construct step of one message type into one small function.

    The generated source contains only integer indices and fixed names (no data from frames
    or from the dialect's strings), so evaluating it is as safe as ``collections.namedtuple``.
    Calling the class with positional arguments lets its own constructor decode strings and
    set every attribute exactly as pymavlink's ``decode`` does (``msgtype(*tlist)``).
    """
    arguments = ", ".join(_argument_expressions(msgtype))
    source = (
        "def build(buffer, offset):\n"
        "    t = _unpack_from(buffer, offset)\n"
        "    try:\n"
        f"        return _cls({arguments})\n"
        "    except Exception as emsg:\n"
        "        raise _error('Unable to instantiate MAVLink message of type %s : %s' % (_cls, emsg))\n"
    )
    namespace: dict[str, Any] = {"_unpack_from": msgtype.unpacker.unpack_from, "_cls": msgtype, "_list": list, "_error": error}
    exec(compile(source, f"<fast_decode {msgtype.__name__}>", "exec"), namespace)  # noqa: S102 - see docstring
    return _Spec(namespace["build"], bytes([msgtype.crc_extra]), msgtype.unpacker.size, source)


class FrameDecoder:
    """Decoder of whole MAVLink frames, equivalent to ``codec.decode(bytearray(frame))`` but faster.

    Parameters
    ----------
    codec : MAVLink
        The pymavlink codec whose dialect (message classes, ``mavlink_map``) and signing state
        apply, e.g. ``protocol.mavlink.new_codec(sysid, compid)``. Frames outside the fast
        case are decoded by ``codec.decode``, so its signing counters advance as usual.
    """

    __slots__ = ("_codec", "_dialect", "_specs", "_header", "_error", "_crc16")

    def __init__(self, codec: Any) -> None:
        self._codec = codec
        # the module whose globals pymavlink's decode reads (mavlink_map, MAVLINK_IGNORE_CRC, ...)
        self._dialect = sys.modules[type(codec).decode.__module__]
        self._specs: dict[int, _Spec] = {}
        self._header = self._dialect.MAVLink_header
        self._error = self._dialect.MAVError
        self._crc16 = fastcrc.crc16.mcrf4xx

    @property
    def codec(self) -> Any:
        """The pymavlink codec this decoder stands in for (and delegates odd frames to)."""
        return self._codec

    def _spec(self, msg_id: int) -> _Spec | None:
        """The cached spec for ``msg_id``, or ``None`` when the dialect does not know the id."""
        msgtype = self._dialect.mavlink_map.get(msg_id)
        if msgtype is None:
            return None
        spec = self._specs[msg_id] = _build_spec(msgtype, self._error)
        return spec

    def decode(self, data: bytes | bytearray) -> Any:
        """Decode exactly one whole frame (MAVLink 1 or 2, with its CRC and any signature).

        Parameters
        ----------
        data : bytes or bytearray
            The frame's bytes, from the start marker to the last CRC or signature byte.

        Returns
        -------
        MAVLink_message
            What ``codec.decode(bytearray(data))`` returns (``MAVLink_unknown`` for ids
            outside the dialect).

        Raises
        ------
        MAVError
            Where pymavlink raises it, with its message ("invalid MAVLink CRC ..." for a
            checksum mismatch).
        """
        size = len(data)
        tail = 2  # bytes after the payload: the CRC, and a signature block when signed
        if size >= 12 and data[0] == _MARKER_V2:
            mlen = data[1]
            incompat_flags = data[2]
            if incompat_flags == _FLAG_SIGNED:
                tail = 15
            elif incompat_flags:
                return self._codec.decode(bytearray(data))
            if mlen != size - 10 - tail:
                return self._codec.decode(bytearray(data))
            msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
            compat_flags = data[3]
            seq, src_system, src_component = data[4], data[5], data[6]
            header_len = 10
        elif size >= 8 and data[0] == _MARKER_V1:
            mlen = data[1]
            if mlen != size - 8:
                return self._codec.decode(bytearray(data))
            msg_id = data[5]
            incompat_flags = compat_flags = 0
            seq, src_system, src_component = data[2], data[3], data[4]
            header_len = 6
        else:
            return self._codec.decode(bytearray(data))
        if self._codec.signing.secret_key is not None:
            # pymavlink's signing policy (allow_unsigned_callback, counters) applies: let it run
            return self._codec.decode(bytearray(data))
        spec = self._specs.get(msg_id) or self._spec(msg_id)
        if spec is None:
            return self._codec.decode(bytearray(data))

        crc = data[-tail] | (data[1 - tail] << 8)
        crc16 = self._crc16
        checked = data[1:-tail]  # the checksummed bytes; the payload starts at header_len - 1 in them
        expected = crc16(spec.crc_extra, crc16(checked, _CRC_INIT))
        if crc != expected:
            if self._dialect.MAVLINK_IGNORE_CRC:
                return self._codec.decode(bytearray(data))
            raise self._error("invalid MAVLink CRC in msgID %u 0x%04x should be 0x%04x" % (msg_id, crc, expected))

        if mlen >= spec.size:
            # longer payloads (newer dialect) are cut to the message's size, as pymavlink does
            msg = spec.build(checked, header_len - 1)
        else:
            # MAVLink 2 drops trailing zero bytes: put them back
            msg = spec.build(checked + _ZEROS[spec.size - mlen], header_len - 1)
        msgbuf = bytearray(data)
        msg._signed = False
        msg._msgbuf = msgbuf
        # pymavlink slices from 6 for both versions (for MAVLink 2 this includes 4 header bytes)
        msg._payload = msgbuf[6:-tail]
        if tail == 15:
            self._codec.signing.sig_count += 1  # as pymavlink counts a signed frame it cannot check
        msg._crc = crc
        msg._header = self._header(msg_id, incompat_flags, compat_flags, mlen, seq, src_system, src_component)
        return msg

