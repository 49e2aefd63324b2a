"""Reading a hapgs recording through its MCAP index: :class:`Recording`.

Manoeuvres are found from the ``/events`` channel (``manoeuvre.start`` / ``manoeuvre.end``
/ ``manoeuvre.abort`` with field ``manoeuvre_id``), and channels are read for a time range
only (the reader seeks to the chunks whose index overlaps it).

Example
-------
>>> import tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "empty.mcap"
>>> _ = p.write_bytes(b"")
>>> try:
...     Recording(p)
... except RecordingError as exc:
...     print("not an MCAP" in str(exc))
True
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader

from telemetry.channels import STANDARD_CHANNELS, ChannelMap
from telemetry.recording.index import IndexedMessages
from telemetry.recording.io import ProtobufDecoderFactory, decoder_factories
from telemetry.recording.recorder import EVENTS_TOPIC, RAW_TOPIC
from telemetry.recording.errors import RecordingError
from telemetry.recording.recover import MCAP_MAGIC

__all__ = ["Recording", "FlownManoeuvre", "Event", "ChannelSeries"]

_BOOT_TIME_LIMIT_NS = 10**18  # larger vehicle times are Unix time_usec, not time since boot


@dataclass(frozen=True, slots=True)
class Event:
    """One ground-station event from ``/events``."""

    time_ns: int
    level: int
    name: str
    message: str
    fields: dict[str, Any]


@dataclass(frozen=True, slots=True)
class FlownManoeuvre:
    """One flown manoeuvre: ``status`` is ``completed``, ``aborted`` or ``incomplete``."""

    index: int
    manoeuvre_id: str
    start_ns: int
    end_ns: int
    status: str
    events: tuple[Event, ...]

    @property
    def duration_s(self) -> float:
        """Start to end, seconds."""
        return (self.end_ns - self.start_ns) / 1e9


@dataclass(frozen=True, slots=True)
class ChannelSeries:
    """Samples of one channel: ``time_ns`` (UTC, int64) and ``values`` (float64), same length."""

    name: str
    unit: str
    time_ns: np.ndarray
    values: np.ndarray


class Recording:
    """An indexed hapgs MCAP recording opened for random access."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        if self._file.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            self._file.close()
            raise RecordingError(f"{self.path} is not an MCAP file (bad magic)")
        self._file.seek(0)
        try:
            self._reader = make_reader(self._file, decoder_factories=decoder_factories())
            self.summary = self._reader.get_summary()
        except (McapError, ValueError, EOFError) as exc:
            self._file.close()
            raise RecordingError(f"{self.path} has no readable index ({exc}); run `hapgs mcap recover {self.path}`") from exc
        if self.summary is None:
            self._file.close()
            raise RecordingError(f"{self.path} has no summary/index (truncated?); run `hapgs mcap recover {self.path}`")
        if not self.summary.chunk_indexes:
            # a complete file that was closed cleanly with nothing in it is empty, not broken
            count = self.summary.statistics.message_count if self.summary.statistics else 0
            self._file.close()
            if count == 0:
                raise RecordingError(f"{self.path} is a complete recording with no messages: nothing was received")
            raise RecordingError(f"{self.path} has no chunk index; run `hapgs mcap recover {self.path}`")
        self.topics = {c.topic: c for c in self.summary.channels.values()}  # the last channel of a topic
        self._channels_of: dict[str, list[Any]] = defaultdict(list)  # a topic re-registered (new map) has several
        for channel in self.summary.channels.values():
            self._channels_of[channel.topic].append(channel)
        self._index = IndexedMessages(self._file, self.summary)
        self._protobuf = ProtobufDecoderFactory()
        self.channel_map = self._load_channel_map()
        stats = self.summary.statistics
        self.start_ns = stats.message_start_time if stats else min(ci.message_start_time for ci in self.summary.chunk_indexes)
        self.end_ns = stats.message_end_time if stats else max(ci.message_end_time for ci in self.summary.chunk_indexes)

    def close(self) -> None:
        """Close the file."""
        self._file.close()

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def message_count(self, topic: str) -> int:
        """Messages on ``topic`` according to the summary statistics."""
        if self.summary.statistics is None:
            return 0
        counts = self.summary.statistics.channel_message_counts
        return sum(counts.get(channel.id, 0) for channel in self._channels_of.get(topic, ()))

    def metadata(self) -> dict[str, dict[str, str]]:
        """All metadata records by name (later records win)."""
        return {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}

    def _load_channel_map(self) -> ChannelMap:
        cmap = ChannelMap.protocol_default()
        try:
            for attachment in self._reader.iter_attachments():
                if attachment.name == "channel_map.json":
                    cmap = ChannelMap.from_json(attachment.data)
        except (McapError, ValueError):
            pass  # keep the protocol default
        return cmap

    # ------------------------------------------------------------------ events
    def events(self) -> list[Event]:
        """Every event on ``/events`` in time order."""
        if EVENTS_TOPIC not in self.topics:
            return []
        out = []
        for _schema, _channel, message, decoded in self._reader.iter_decoded_messages(topics=[EVENTS_TOPIC], log_time_order=True):
            try:
                fields = json.loads(decoded.fields_json) if decoded.fields_json else {}
            except ValueError:
                fields = {}
            out.append(Event(message.log_time, int(decoded.level), decoded.name, decoded.message, fields))
        return out

    def manoeuvres(self) -> list[FlownManoeuvre]:
        """Flown manoeuvres paired from start/end/abort events, in flight order."""
        flown: list[FlownManoeuvre] = []
        open_ones: dict[str, tuple[int, list[Event]]] = {}
        for event in self.events():
            mid = str(event.fields.get("manoeuvre_id", ""))
            if event.name == "manoeuvre.start" and mid:
                if mid in open_ones:  # a start without an end: close it here
                    start, evs = open_ones.pop(mid)
                    flown.append(FlownManoeuvre(len(flown), mid, start, event.time_ns, "incomplete", tuple(evs)))
                open_ones[mid] = (event.time_ns, [event])
            elif event.name in ("manoeuvre.end", "manoeuvre.abort"):
                if not mid and len(open_ones) == 1:
                    mid = next(iter(open_ones))
                if mid in open_ones:
                    start, evs = open_ones.pop(mid)
                    status = "completed" if event.name == "manoeuvre.end" else "aborted"
                    flown.append(FlownManoeuvre(len(flown), mid, start, event.time_ns, status, tuple(evs + [event])))
            else:
                for _start, evs in open_ones.values():
                    evs.append(event)
        for mid, (start, evs) in open_ones.items():
            flown.append(FlownManoeuvre(len(flown), mid, start, self.end_ns, "incomplete", tuple(evs)))
        flown.sort(key=lambda m: m.start_ns)
        return [FlownManoeuvre(i, m.manoeuvre_id, m.start_ns, m.end_ns, m.status, m.events) for i, m in enumerate(flown)]

    # ------------------------------------------------------------------ channels
    def channel_topics(self) -> list[str]:
        """Topics that carry engineering channels (``/eng/*`` and the standard messages)."""
        wanted = [t for t in self.topics if t.startswith("/eng/")]
        wanted += [f"/mavlink/{name}" for name in STANDARD_CHANNELS if f"/mavlink/{name}" in self.topics]
        return wanted

    def read_channels(self, start_ns: int | None = None, end_ns: int | None = None, *, topics: Iterable[str] | None = None) -> dict[str, ChannelSeries]:
        """Every engineering channel between ``start_ns`` and ``end_ns`` (UTC ns, inclusive).

        Samples are timed by the vehicle clock mapped to UTC where the message carries one
        (removes network jitter), else by the receive time.
        """
        topics = list(topics) if topics is not None else self.channel_topics()
        times: dict[str, list[int]] = defaultdict(list)
        vtimes: dict[str, list[int]] = defaultdict(list)
        values: dict[str, list[float]] = defaultdict(list)
        units = self.channel_map.units
        offsets: list[int] = []
        for topic, log_time, vehicle_ns, pairs in self._iter_channel_values(topics, start_ns, end_ns):
            if vehicle_ns:
                offsets.append(log_time - vehicle_ns)
            for name, value in pairs:
                times[name].append(log_time)
                vtimes[name].append(vehicle_ns)
                values[name].append(value)
        offset = min(offsets) if offsets else 0
        out = {}
        for name in values:
            t = np.asarray(times[name], dtype=np.int64)
            v = np.asarray(vtimes[name], dtype=np.int64)
            if offsets and np.all(v > 0):
                t = v + offset
            order = np.argsort(t, kind="stable")
            out[name] = ChannelSeries(name, units.get(name, ""), t[order], np.asarray(values[name], dtype=np.float64)[order])
        return out

    def _iter_channel_values(self, topics: list[str], start_ns: int | None,
                             end_ns: int | None) -> Iterator[tuple[str, int, int, list[tuple[str, float]]]]:
        field_maps: dict[int, dict[str, str]] = {}
        decoders, channels = {}, {}
        for topic in topics:
            for channel in self._channels_of.get(topic, ()):
                decoder = self._protobuf.decoder_for(channel.message_encoding, self.summary.schemas.get(channel.schema_id))
                if decoder is None:
                    continue
                decoders[channel.id], channels[channel.id] = decoder, channel
                if topic.startswith("/eng/"):
                    field_maps[channel.id] = json.loads(channel.metadata.get("fields", "{}"))
        for channel_id, log_time, data in self._index.iter(decoders, start_ns, end_ns):
            decoded = decoders[channel_id](data)
            topic = channels[channel_id].topic
            if topic.startswith("/eng/"):
                fmap = field_maps[channel_id]
                pairs = [(fmap[f], float(getattr(decoded, f))) for f in fmap]
                vehicle_ns = int(decoded.vehicle_time_ns)
                yield topic, log_time, vehicle_ns if vehicle_ns < _BOOT_TIME_LIMIT_NS else 0, pairs
                continue
            name = topic[len("/mavlink/"):]
            pairs = list((self.channel_map.standard_values(name, decoded) or {}).items())
            vehicle = getattr(decoded, "time_boot_ms", None)
            vehicle_ns = vehicle * 1_000_000 if vehicle is not None else getattr(decoded, "time_usec", 0) * 1000
            yield topic, log_time, int(vehicle_ns) if vehicle_ns < _BOOT_TIME_LIMIT_NS else 0, pairs

    def iter_raw(self, start_ns: int | None = None, end_ns: int | None = None) -> Iterator[tuple[int, bytes]]:
        """``(log_time_ns, frame)`` of every received frame in time order."""
        for _s, _c, message in self._reader.iter_messages(topics=[RAW_TOPIC], starting_at=start_ns, ending_at=end_ns, log_time_order=True):
            yield message.log_time, message.data

    def iter_all(self, start_ns: int | None = None, end_ns: int | None = None) -> Iterator[tuple[Any, Any, Any]]:
        """``(schema, channel, message)`` of every message in a time range (for slicing)."""
        return self._reader.iter_messages(starting_at=start_ns, ending_at=end_ns, log_time_order=True)
