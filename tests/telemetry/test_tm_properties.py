"""Property tests (hypothesis) for the MAVLink decoder and the link's receiver (issue 12).

Arbitrary bytes in -> counted errors or correct messages, never an exception out of the
component. "Correct" is pymavlink's own robust parser on the same bytes: same messages (type
and frame bytes), same garbage bytes, bad CRCs and malformed frames. Bytes are drawn as a mix
of real frames (MAVLink 1 and 2, signed and not), flipped bytes, cut frames and garbage.
Bounded for CI, derandomized so a failure reproduces.
"""

from __future__ import annotations

import time

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.mavlink import mavlink, new_codec
from protocol.signing import MessageSigning, signing_timestamp
from telemetry.link.decode import FrameDecoder
from telemetry.link.receiver import Receiver
from telemetry.link.subscribers import Subscribers

PROPERTY = settings(max_examples=200, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
KEY = bytes(range(32))
_SIGNER = MessageSigning(KEY, link_id=2, clock_ns=lambda: 1_700_000_000 * 10**9)


def _messages():
    return [
        mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
        mavlink.MAVLink_attitude_message(123, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0),
        mavlink.MAVLink_debug_float_array_message(5, b"FHP", 1, [10.0, 1.0] + [0.0] * 56),
        mavlink.MAVLink_statustext_message(4, b"HPG: hello"),
        mavlink.MAVLink_command_ack_message(31012, 2, 0, 8, 255, 190),
        mavlink.MAVLink_named_value_int_message(7, b"PLY_STATE", 3),
    ]


@st.composite
def frame_soup(draw) -> bytes:
    """A byte string made of frames, mutated frames and garbage, in any order."""
    codec = new_codec(draw(st.integers(1, 255)), draw(st.integers(0, 255)))
    parts = []
    for _ in range(draw(st.integers(0, 8))):
        kind = draw(st.sampled_from(["frame", "v1", "signed", "flipped", "cut", "garbage", "marker"]))
        msg = draw(st.sampled_from(_messages()))
        codec.seq = draw(st.integers(0, 255))
        frame = bytes(msg.pack(codec, force_mavlink1=kind == "v1" and msg.get_msgId() < 256))
        if kind == "signed":
            frame = _SIGNER.sign(frame)
        elif kind == "flipped":
            data = bytearray(frame)
            data[draw(st.integers(0, len(data) - 1))] ^= draw(st.integers(1, 255))
            frame = bytes(data)
        elif kind == "cut":
            frame = frame[:draw(st.integers(0, len(frame) - 1))]
        elif kind == "garbage":
            frame = draw(st.binary(max_size=300))
        elif kind == "marker":
            frame = bytes([draw(st.sampled_from([0xFD, 0xFE]))]) + draw(st.binary(max_size=40))
        parts.append(frame)
    return b"".join(parts)


def _reference(data: bytes) -> tuple[list[tuple[str, bytes]], dict[str, int]]:
    """What pymavlink's robust parser makes of ``data`` (a fresh parser, as for one datagram)."""
    codec = new_codec(0, 0)
    counts = {"garbage_bytes": 0, "bad_crc": 0, "malformed": 0}
    out = []
    for msg in codec.parse_buffer(data) or []:
        if msg.get_type() == "BAD_DATA":
            if msg.reason == "Bad prefix":
                counts["garbage_bytes"] += len(msg.data)
            elif "CRC" in msg.reason:
                counts["bad_crc"] += 1
            else:
                counts["malformed"] += 1
        else:
            out.append((msg.get_type(), bytes(msg.get_msgbuf())))
    counts["truncated"] = int(codec.buf_len() > 0)
    return out, counts


class _Transport:
    def __init__(self, datagram: bool) -> None:
        self.datagram = datagram
        self.batched = True  # nothing arrives through it: the test feeds the decoder directly

    def recv_batch(self, timeout_s: float):
        time.sleep(timeout_s)
        return []


_RECEIVERS: dict[bool, tuple[Receiver, list]] = {}


def _receiver(datagram: bool, signing=None):
    """A receiver (one per mode, made once: its idle thread costs 50 ms to stop) in a fresh state."""
    if datagram not in _RECEIVERS:
        delivered: list[tuple[str, bytes]] = []
        subscribers = Subscribers()
        subscribers.subscribe(lambda r: delivered.append((r.msg.get_type(), bytes(r.raw))))
        _RECEIVERS[datagram] = (Receiver(_Transport(datagram), subscribers, answer_timesync=lambda m: None),
                                delivered)
    receiver, delivered = _RECEIVERS[datagram]
    for counters in (receiver.counters, receiver.signing_counters):
        for name in counters:
            counters[name] = 0
    receiver.rejected_by_source.clear()
    receiver._pending = b""  # noqa: SLF001 - a new stream
    receiver.signing = signing
    delivered.clear()
    return receiver, delivered


@PROPERTY
@given(frame_soup())
def test_a_datagram_of_anything_is_split_exactly_as_pymavlink_would(data):
    receiver, delivered = _receiver(datagram=True)
    receiver._decode_chunk(1, data)  # noqa: SLF001 - the decoder's one entry point
    expected, counts = _reference(data)
    assert delivered == expected
    for name, value in counts.items():
        assert receiver.counters[name] == value, (name, receiver.counters, counts)
    assert receiver.counters["packets"] == len(expected)


@PROPERTY
@given(st.lists(frame_soup(), max_size=4), st.data())
def test_a_stream_cut_anywhere_gives_what_the_whole_stream_gives(soups, data):
    stream = b"".join(soups)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=6)))
    receiver, delivered = _receiver(datagram=False)
    last = 0
    for cut in cuts + [len(stream)]:
        receiver._decode_chunk(1, stream[last:cut])  # noqa: SLF001
        last = cut
    expected, counts = _reference(stream)
    assert delivered == expected
    for name in ("garbage_bytes", "bad_crc", "malformed"):
        assert receiver.counters[name] == counts[name], name


@PROPERTY
@given(frame_soup())
def test_with_signing_on_only_frames_signed_with_the_key_get_through(data):
    checker = MessageSigning(KEY, clock_ns=lambda: 1_700_000_000 * 10**9)
    receiver, delivered = _receiver(datagram=True, signing=checker)
    receiver._decode_chunk(1, data)  # noqa: SLF001
    for _kind, raw in delivered:
        assert raw[0] == 0xFD and raw[2] & 1  # signed ...
        assert MessageSigning(KEY, clock_ns=lambda: 1_700_000_000 * 10**9).check(raw) == "ok"  # ... with our key
    refused = receiver.signing_counters
    assert refused["signed_ok"] == len(delivered)
    assert sum(receiver.rejected_by_source.values()) == (refused["unsigned_rejected"] + refused["bad_signature"]
                                                          + refused["signature_replay"])


@PROPERTY
@given(st.one_of(frame_soup(), st.binary(max_size=300)))
def test_frame_decoder_raises_only_what_pymavlink_raises(data):
    """FrameDecoder on any bytes: pymavlink's result, or pymavlink's MAVError (nothing else)."""
    reference, fast_codec = new_codec(255, 190), new_codec(255, 190)
    fast = FrameDecoder(fast_codec)
    try:
        expected = reference.decode(bytearray(data))
    except mavlink.MAVError as exc:
        expected = exc
    except Exception as exc:  # noqa: BLE001 - pymavlink itself fails on some bytes (e.g. an empty buffer)
        expected = exc
    try:
        actual = fast.decode(data)
    except Exception as exc:  # noqa: BLE001
        actual = exc
    if isinstance(expected, Exception):
        assert type(actual) is type(expected) and str(actual) == str(expected)
    else:
        assert type(actual) is type(expected) and _state(actual) == _state(expected)


def _state(msg) -> dict:
    """A decoded message's attributes, its header compared by value."""
    state = dict(msg.__dict__)
    if isinstance(state.get("_header"), mavlink.MAVLink_header):
        state["_header"] = dict(state["_header"].__dict__)
    return state


def test_signing_timestamps_are_monotonic_under_a_frozen_clock():
    signer = MessageSigning(KEY, clock_ns=lambda: 1_700_000_000 * 10**9)
    frame = bytes(_messages()[0].pack(new_codec(1, 1)))
    stamps = [int.from_bytes(signer.sign(frame)[-12:-6], "little") for _ in range(5)]
    assert stamps == sorted(set(stamps)) and stamps[0] >= signing_timestamp(1_700_000_000 * 10**9)


def teardown_module() -> None:
    for receiver, _ in _RECEIVERS.values():
        receiver.close(drain_s=0)
