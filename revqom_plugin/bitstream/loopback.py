"""Loopback demo: a sender and a receiver process exchange tiled ReVQom packets over UDP.

Both processes are started with :mod:`multiprocessing` and talk over a UDP socket bound
to 127.0.0.1 only. The sender encodes each frame into tile packets (optionally under a
byte budget), drops packets at random with the configured loss rate (and may flip a bit
in some, which the CRC catches), sends the rest, then a small end-of-frame datagram.
The receiver looks the codebooks up in a :class:`CodebookRegistry` loaded from the
codebook file, assembles each frame with a :class:`TileAssembler` and reports the
received bytes, lost tiles, valid pixels and latency (sender's encode start to
receiver's decoded frame; both use ``time.monotonic``, one clock on one machine).
Everything is bounded: a fixed number of frames, socket timeouts, an overall deadline.

The processes use numpy only (``revqom_plugin.bitstream``); ``tools/loopback_demo.py``
makes the frames, from random maps or from a small trained codec.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import socket
import struct
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

from .codebook_file import load_codebooks, save_codebooks
from .codebook_set import CodebookSet
from .message_v2 import peek_header
from .registry import CodebookRegistry
from .tiles import TileAssembler, encode_frame, encode_tiles, tile_grid

HOST = "127.0.0.1"
_END = struct.Struct("<4sIdII")  # b"RVQE", frame id, t0 (monotonic), packets sent, packets dropped
_END_MAGIC = b"RVQE"
_BYE = b"RVQB"
_MAX_DATAGRAM = 65507


@dataclass
class FrameReport:
    frame_id: int
    packets: int = 0
    dropped: int = 0
    corrupted: int = 0
    sent_bytes: int = 0
    received_packets: int = 0
    received_bytes: int = 0
    rejected: int = 0
    valid_fraction: float = 0.0
    mean_stages: float = 0.0
    latency_ms: float | None = None
    exact: bool | None = None
    complete: bool = False


@dataclass
class DemoReport:
    frames: list[FrameReport] = field(default_factory=list)
    tiles_per_frame: int = 0
    wall_s: float = 0.0
    sender_ok: bool = False
    receiver_ok: bool = False

    @property
    def lost_packets(self) -> int:
        return sum(f.packets - f.received_packets for f in self.frames)

    def summary(self) -> dict[str, float]:
        latencies = [f.latency_ms for f in self.frames if f.latency_ms is not None]
        return {
            "frames": len(self.frames),
            "frames_received": sum(f.complete for f in self.frames),
            "packets": sum(f.packets for f in self.frames),
            "dropped": sum(f.dropped for f in self.frames),
            "corrupted": sum(f.corrupted for f in self.frames),
            "lost_packets": self.lost_packets,
            "sent_bytes": sum(f.sent_bytes for f in self.frames),
            "received_bytes": sum(f.received_bytes for f in self.frames),
            "mean_valid_fraction": float(np.mean([f.valid_fraction for f in self.frames])) if self.frames else 0.0,
            "median_latency_ms": float(np.median(latencies)) if latencies else float("nan"),
            "max_latency_ms": float(np.max(latencies)) if latencies else float("nan"),
        }


# ------------------------------------------------------------------------ sender
def _sender(
    codebook_path: str, frames_path: str, port: int, options: dict, results: mp.Queue
) -> None:
    try:
        code_set = load_codebooks(codebook_path).codebook_set
        frames = np.load(frames_path, allow_pickle=False)
        rng = np.random.default_rng(options["seed"])
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        address = (HOST, port)
        stats = []
        for frame_id, indices in enumerate(frames):
            t0 = time.monotonic()
            if options["tile_size"]:
                packets = encode_tiles(
                    indices, code_set, tile_size=options["tile_size"], coding=options["coding"],
                    stages_per_packet=options["stages_per_packet"], max_bytes=options["max_bytes"],
                    frame_id=frame_id, agent_id=options["agent_id"],
                )
            else:
                packets = [encode_frame(indices, code_set, coding=options["coding"], max_bytes=options["max_bytes"],
                                        frame_id=frame_id, agent_id=options["agent_id"])]
            dropped = corrupted = sent_bytes = 0
            for data in packets:
                if len(data) > _MAX_DATAGRAM:
                    raise ValueError(f"a packet of {len(data)} bytes does not fit a UDP datagram: use tiles")
                sent_bytes += len(data)
                if rng.random() < options["loss"]:
                    dropped += 1
                    continue
                if rng.random() < options["corrupt"]:
                    flipped = bytearray(data)
                    flipped[int(rng.integers(len(flipped)))] ^= 1 << int(rng.integers(8))
                    data = bytes(flipped)
                    corrupted += 1
                sock.sendto(data, address)
            sock.sendto(_END.pack(_END_MAGIC, frame_id, t0, len(packets), dropped), address)
            stats.append((frame_id, len(packets), dropped, corrupted, sent_bytes))
            time.sleep(options["interval"])
        for _ in range(3):
            sock.sendto(_BYE, address)
        sock.close()
        results.put(("sender", stats))
    except Exception as error:  # report, never hang the parent
        results.put(("sender_error", f"{type(error).__name__}: {error}"))


# ---------------------------------------------------------------------- receiver
def _receiver(
    codebook_path: str, height: int, width: int, truth_path: str | None, deadline_s: float,
    results: mp.Queue,
) -> None:
    try:
        registry = CodebookRegistry()
        registry.add_file(codebook_path, name="demo")
        truth = np.load(truth_path, allow_pickle=False) if truth_path else None
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # the kernel may cap it
        sock.bind((HOST, 0))
        sock.settimeout(0.05)
        results.put(("port", sock.getsockname()[1]))
        assemblers: dict[int, TileAssembler] = {}
        reports = []
        deadline = time.monotonic() + deadline_s
        idle_since = time.monotonic()
        while time.monotonic() < deadline:
            try:
                data, _ = sock.recvfrom(_MAX_DATAGRAM + 1)
            except TimeoutError:
                if time.monotonic() - idle_since > 2.0:
                    break  # the sender is gone
                continue
            idle_since = time.monotonic()
            if data[:4] == _BYE:
                break
            if len(data) == _END.size and data[:4] == _END_MAGIC:
                _, frame_id, t0, _, _ = _END.unpack(data)
                assembler = assemblers.pop(frame_id, None) or TileAssembler(registry, height, width, frame_id=frame_id)
                assembly = assembler.result()
                if assembly.codebooks is not None:
                    assembly.decode_sum()  # what a fusion stage would use
                latency = (time.monotonic() - t0) * 1e3
                exact = None
                if truth is not None and assembly.accepted:
                    expected = np.where(np.arange(truth.shape[1])[:, None, None] < assembly.stage_counts,
                                        truth[frame_id], -1)
                    exact = bool(np.array_equal(assembly.prefix_indices(), expected))
                reports.append(dict(
                    frame_id=frame_id, received_packets=assembly.accepted, received_bytes=assembly.received_bytes,
                    rejected=len(assembly.rejected), valid_fraction=assembly.valid_fraction,
                    mean_stages=float(assembly.stage_counts.mean()), latency_ms=latency, exact=exact, complete=True,
                ))
                continue
            header = peek_header(data)
            if header is None:
                continue  # not ours; a corrupted header is also caught by the assembler's CRC check
            frame_id = header["frame_id"]
            if frame_id not in assemblers and len(assemblers) >= 64:
                continue  # bounded state: ignore floods of new frame ids
            assembler = assemblers.setdefault(frame_id, TileAssembler(registry, height, width, frame_id=frame_id))
            assembler.add(data)
        sock.close()
        results.put(("receiver", reports))
    except Exception as error:
        results.put(("receiver_error", f"{type(error).__name__}: {error}"))


# -------------------------------------------------------------------------- run
def run_loopback(
    code_set: CodebookSet,
    frames: np.ndarray,
    *,
    loss: float = 0.1,
    corrupt: float = 0.0,
    max_bytes: int | None = None,
    tile_size: int | None = 32,
    stages_per_packet: int | None = None,
    coding: str = "auto",
    interval: float = 0.01,
    seed: int = 0,
    deadline_s: float = 30.0,
    start_method: str = "spawn",
    verify: bool = True,
) -> DemoReport:
    """Send ``frames`` [F, n_q, H, W] from a sender process to a receiver process over UDP.

    Args:
        loss: probability that a packet is dropped.
        corrupt: probability that a sent packet has one bit flipped (refused by the CRC).
        max_bytes: byte budget per frame (all its packets), None for no budget.
        tile_size: tile side; None sends one whole-map message per frame.
        deadline_s: the receiver stops after this long whatever happens; the parent
            waits a little longer, then terminates the processes it started.
    """
    frames = np.asarray(frames)
    if frames.ndim != 4:
        raise ValueError(f"frames must be [F, n_q, H, W], got {frames.shape}")
    if not (0.0 <= loss <= 1.0 and 0.0 <= corrupt <= 1.0):
        raise ValueError("loss and corrupt are probabilities")
    height, width = frames.shape[2:]
    report = DemoReport(tiles_per_frame=len(tile_grid(height, width, tile_size)) if tile_size else 1)
    context = mp.get_context(start_method)
    results: mp.Queue = context.Queue()
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="revqom-loopback-") as workdir:
        codebook_path = os.path.join(workdir, "codebooks.safetensors")
        frames_path = os.path.join(workdir, "frames.npy")
        save_codebooks(codebook_path, code_set, {"name": "demo"})
        np.save(frames_path, frames.astype(np.int64), allow_pickle=False)
        receiver = context.Process(
            target=_receiver, args=(codebook_path, height, width, frames_path if verify else None, deadline_s, results),
            name="revqom-receiver", daemon=True,
        )
        receiver.start()
        collected: dict[str, object] = {}
        sender = None
        try:
            kind, value = results.get(timeout=60.0)
            if kind != "port":
                raise RuntimeError(f"receiver failed to start: {value}")
            options = dict(seed=seed, loss=loss, corrupt=corrupt, max_bytes=max_bytes, tile_size=tile_size,
                           stages_per_packet=stages_per_packet, coding=coding, interval=interval, agent_id=1)
            sender = context.Process(target=_sender, args=(codebook_path, frames_path, int(value), options, results),
                                     name="revqom-sender", daemon=True)
            sender.start()
            end = time.monotonic() + deadline_s + 60.0
            while len(collected) < 2 and time.monotonic() < end:
                try:
                    kind, value = results.get(timeout=0.5)
                except queue.Empty:
                    if not receiver.is_alive() and not sender.is_alive() and results.empty():
                        break
                    continue
                collected[kind.replace("_error", "")] = (kind, value)
        finally:
            for process in (sender, receiver):
                if process is not None:
                    process.join(timeout=5.0)
                    if process.is_alive():
                        process.terminate()
                        process.join(timeout=5.0)
    report.wall_s = time.monotonic() - start
    sent = collected.get("sender")
    received = collected.get("receiver")
    if sent is None or sent[0] != "sender":
        raise RuntimeError(f"sender failed: {sent[1] if sent else 'no report'}")
    if received is None or received[0] != "receiver":
        raise RuntimeError(f"receiver failed: {received[1] if received else 'no report'}")
    report.sender_ok = report.receiver_ok = True
    by_frame = {r["frame_id"]: r for r in received[1]}  # type: ignore[index]
    for frame_id, packets, dropped, corrupted, sent_bytes in sent[1]:  # type: ignore[misc]
        row = FrameReport(frame_id, packets, dropped, corrupted, sent_bytes)
        for key, value in by_frame.get(frame_id, {}).items():
            setattr(row, key, value)
        report.frames.append(row)
    return report


def format_report(report: DemoReport) -> str:
    lines = [
        "| frame | packets | dropped | corrupted | sent B | received B | lost tiles | valid % | stages | latency ms | exact |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for f in report.frames:
        latency = "-" if f.latency_ms is None else f"{f.latency_ms:.1f}"
        lines.append(
            f"| {f.frame_id} | {f.packets} | {f.dropped} | {f.corrupted} | {f.sent_bytes} | {f.received_bytes} | "
            f"{f.packets - f.received_packets} | {100 * f.valid_fraction:.1f} | {f.mean_stages:.2f} | {latency} | "
            f"{'-' if f.exact is None else ('yes' if f.exact else 'NO')} |"
        )
    s = report.summary()
    lines.append(
        f"\n{s['frames_received']}/{s['frames']} frames, {s['packets']} packets ({report.tiles_per_frame} tiles/frame), "
        f"{s['dropped']} dropped, {s['corrupted']} corrupted, {s['lost_packets']} not used; "
        f"{s['sent_bytes']} bytes sent, {s['received_bytes']} received; mean valid {100 * s['mean_valid_fraction']:.1f} %; "
        f"latency median {s['median_latency_ms']:.1f} ms, max {s['max_latency_ms']:.1f} ms; wall {report.wall_s:.1f} s"
    )
    return "\n".join(lines)
