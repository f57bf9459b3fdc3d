"""Drive logs: MCAP files from ROS 1, ROS 2 and Foxglove, read as frames with steering in 1/r.

`reader` opens a log (`open_recording`) and finds its camera and steering; `index` locates every
message from the MCAP message indexes without decompressing, checking chunk CRCs and every
index entry as it reads; `limits` caps what a file can make it allocate; `images` decodes camera
messages (image headers checked against the limit before any pixel);
`steering` knows the steering dialects and their units, with `vehicle`'s bicycle model turning
angles into 1/r; `writer` writes the project's Foxglove-ready layout atomically; `importers`
turn Udacity folders, videos and images into logs. `format` holds what reader and writer share
(topic names, the metadata record, format sniffing), so reading imports neither writer nor
protobuf.
"""

from __future__ import annotations

from pilotnet._lazy import lazy_exports

_EXPORTS = {
    "open_recording": "pilotnet.logs.reader",
    "Recording": "pilotnet.logs.reader",
    "Frame": "pilotnet.logs.reader",
    "CorruptFrameError": "pilotnet.logs.reader",
    "RecordingWarning": "pilotnet.logs.reader",
    "ReadLimits": "pilotnet.logs.limits",
    "RecordingWriter": "pilotnet.logs.writer",
    "Vehicle": "pilotnet.logs.vehicle",
}
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
__all__ = sorted(_EXPORTS)
