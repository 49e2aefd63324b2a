"""hapgs telemetry: MAVLink ingest, engineering channels, MCAP recording, Rerun view, export.

Modules
-------
link        :func:`open_link` → :class:`MavlinkLink` (UDP/TCP/serial, lossless, counted)
udp_pump    the UDP receive process behind a link (drains the socket outside our GIL)
channels    :class:`ChannelMap` (vehicle JSON map + standard messages → named channels)
stream      :class:`EngineeringStream` (``callback(time_ns, {channel: value})``)
recorder    :class:`McapRecorder` (one MCAP per flight, typed protobuf channels, raw frames, events)
recover     :func:`recover_mcap` (truncated recording → valid indexed file)
export      post-flight slices per manoeuvre (mcap/csv/parquet) and a peaks table
rerun_view  live and replayed Rerun view
replay      recording → Rerun / MAVLink link

Error tree (each subclasses a builtin)::

    ValueError
     ├── ConnectionStringError      bad connection string               (transports)
     ├── ChannelMapError            invalid channel-map JSON            (channels)
     ├── RerunModeError             bad --rerun argument                (rerun_view)
     └── RecordingError             not an MCAP / unusable recording    (recording_errors)
          └── ManoeuvreNotFound     (also LookupError)
    ConnectionError
     └── LinkError                  transport failed                    (transports)
          └── NoPeerError           nobody to send to yet
    TimeoutError
     └── LinkTimeout                wait_for / expect saw nothing       (link)
    OSError
     └── RecorderDiskError          the recording could not be written  (recording_errors)
"""
