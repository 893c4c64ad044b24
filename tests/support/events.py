"""Reads the scalars of tensorboard event files (tensorboardX's protobufs; no tensorboard needed)."""

from __future__ import annotations

import struct
from collections import defaultdict
from pathlib import Path


def read_scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    """Tag -> [(step, value), ...] over every ``events.out.tfevents.*`` file in ``folder``.

    The files are TFRecords: per record a little-endian uint64 length, its masked CRC
    (uint32), the serialized ``Event``, and the data's masked CRC (uint32).
    """
    from tensorboardX.proto import event_pb2

    scalars: dict[str, list[tuple[int, float]]] = defaultdict(list)
    for path in sorted(Path(folder).glob("events.out.tfevents.*")):
        data = path.read_bytes()
        offset = 0
        while offset + 12 <= len(data):
            (length,) = struct.unpack_from("<Q", data, offset)
            record = data[offset + 12: offset + 12 + length]
            offset += 12 + length + 4
            event = event_pb2.Event.FromString(record)
            for value in event.summary.value:
                scalars[value.tag].append((event.step, value.simple_value))
    return dict(scalars)
