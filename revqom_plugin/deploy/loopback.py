"""Loopback demo: a sender and a receiver process exchange tiled ReVQom packets over UDP.

Both processes are started with :mod:`multiprocessing` and talk over UDP sockets bound
to 127.0.0.1 only. The sender encodes each frame into tile packets (optionally under a
byte budget), drops packets at random with the configured loss rate (and may flip a bit
in some, which the CRC catches), sends the rest, then a small end-of-frame datagram.
The receiver looks the codebooks up in a :class:`CodebookRegistry` loaded from the
codebook file (and the context-network file, when the codebook set has a learned context
model), assembles each frame with a :class:`TileAssembler` and reports the
received bytes, lost tiles, valid pixels and latency (sender's encode start to
receiver's decoded frame; both use ``time.monotonic``, one clock on one machine).
Everything is bounded: a fixed number of frames, socket timeouts, an overall deadline.

What the receiver trusts (:class:`LoopbackReceiver`):

* datagrams only from the sender's address: the sender binds its socket first and the
  parent tells the receiver that address;
* a data packet only once it is decoded and checked completely (CRC, codebook
  fingerprint in the registry, header fields, map size), before it changes any state;
* at most ``max_incomplete`` frames assembled at once: a new frame evicts the oldest;
* a control datagram (end of frame, bye) only with the right HMAC-SHA256 tag under a
  random key the parent gives both processes for the run; the latency comes from these.

What it refuses is counted by reason (:class:`Refusals`) and shown in the report.

The processes use numpy only (``revqom_plugin.bitstream``); ``revqom-loopback`` (:mod:`.loopback_demo`)
makes the frames, from random maps or from a small trained codec.
"""

from __future__ import annotations

import hashlib
import hmac
import multiprocessing as mp
import os
import queue
import secrets
import socket
import struct
import tempfile
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import Future
from dataclasses import dataclass, field
from multiprocessing.context import BaseContext
from multiprocessing.process import BaseProcess

import numpy as np

from ..bitstream.bundle import is_bundle, peek_bundle_header
from ..bitstream.codebook_file import load_codebooks, save_codebooks
from ..bitstream.codebook_set import CodebookSet
from ..bitstream.context_network_file import save_context_network, with_context_network_file
from ..bitstream.fingerprint import codebook_fingerprint
from ..bitstream.message_v2 import peek_header
from ..bitstream.registry import CodebookRegistry
from ..bitstream.tiles import Assembly, TileAssembler, encode_frame, encode_tiles, tile_grid

HOST = "127.0.0.1"
MAX_DATAGRAM = 65507  # bytes of UDP payload over IPv4
MAX_INCOMPLETE_FRAMES = 64
CONTROL_KEY_BYTES = 32
CONTROL_TAG_BYTES = 16  # HMAC-SHA256 truncated to 128 bits
_END = struct.Struct("<4sIdII")  # b"RVQE", frame id, t0 (s, sender's monotonic), packets sent, packets dropped
_END_MAGIC = b"RVQE"
_BYE_MAGIC = b"RVQB"
_IDLE_S = 2.0  # the receiver stops after this long without a datagram from the sender
_STARTUP_S = 60.0  # the most a process may take to start and report its port
_STOP_S = 5.0  # the most the parent waits for a process to exit before terminating it

Address = tuple[str, int]
Attacker = Callable[[Address], None]


# ----------------------------------------------------------------- control datagrams
def _tag(key: bytes, body: bytes) -> bytes:
    return hmac.new(key, body, hashlib.sha256).digest()[:CONTROL_TAG_BYTES]


def end_of_frame_datagram(key: bytes, frame_id: int, t0: float, packets: int, dropped: int) -> bytes:
    """The signed end-of-frame datagram; ``t0``: the sender's ``time.monotonic()`` (s) at encode start."""
    body = _END.pack(_END_MAGIC, frame_id, t0, packets, dropped)
    return body + _tag(key, body)


def bye_datagram(key: bytes) -> bytes:
    """The signed datagram that tells the receiver the sender is done."""
    return _BYE_MAGIC + _tag(key, _BYE_MAGIC)


def _authenticated_body(key: bytes, data: bytes, body_size: int) -> bytes | None:
    """The ``body_size``-byte body of a control datagram, None unless its length and tag are right."""
    if len(data) != body_size + CONTROL_TAG_BYTES:
        return None
    body = data[:body_size]
    return body if hmac.compare_digest(data[body_size:], _tag(key, body)) else None


# ------------------------------------------------------------------------- reports
@dataclass
class Refusals:
    """What the receiver refused; counts of datagrams, except ``evicted`` (frames).

    Attributes:
        rejected: data packets that failed verification, or that arrived for a frame
            already reported.
        foreign_address: datagrams from an address that is not the sender's.
        unauthenticated_control: control datagrams with a wrong length or tag.
        replayed_control: authenticated end-of-frame datagrams of a frame already reported.
        evicted: incomplete frames dropped to make room for a new one.
    """

    rejected: int = 0
    foreign_address: int = 0
    unauthenticated_control: int = 0
    replayed_control: int = 0
    evicted: int = 0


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
    refusals: Refusals = field(default_factory=Refusals)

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
            "rejected": self.refusals.rejected,
            "foreign_address": self.refusals.foreign_address,
            "unauthenticated_control": self.refusals.unauthenticated_control,
            "replayed_control": self.refusals.replayed_control,
            "evicted": self.refusals.evicted,
        }


# ------------------------------------------------------------------------ sender
@dataclass(frozen=True)
class SenderOptions:
    """How the sender encodes, paces and damages the frames (see :func:`run_loopback`)."""

    loss: float
    corrupt: float
    max_bytes: int | None
    tile_size: int | None
    stages_per_packet: int | None
    coding: str
    interval: float  # seconds between frames
    seed: int
    agent_id: int = 1
    bundle_bytes: int | None = None  # with tiles: tile bundles of at most this many bytes


def _frame_packets(indices: np.ndarray, code_set: CodebookSet, frame_id: int, options: SenderOptions) -> list[bytes]:
    """A frame's tile packets (or its one whole-map message); ValueError if one exceeds a datagram."""
    if options.tile_size:
        packets = encode_tiles(
            indices, code_set, tile_size=options.tile_size, coding=options.coding,
            stages_per_packet=options.stages_per_packet, max_bytes=options.max_bytes,
            frame_id=frame_id, agent_id=options.agent_id, bundle_bytes=options.bundle_bytes,
        )
    else:
        packets = [encode_frame(indices, code_set, coding=options.coding, max_bytes=options.max_bytes,
                                frame_id=frame_id, agent_id=options.agent_id)]
    for data in packets:
        if len(data) > MAX_DATAGRAM:
            raise ValueError(f"a packet of {len(data)} bytes does not fit a UDP datagram: use tiles")
    return packets


def _send_packets(
    sock: socket.socket, address: Address, packets: list[bytes], rng: np.random.Generator, options: SenderOptions
) -> tuple[int, int]:
    """Send ``packets``, dropping or corrupting some at random; returns (dropped, corrupted)."""
    dropped = corrupted = 0
    for data in packets:
        if rng.random() < options.loss:
            dropped += 1
            continue
        if rng.random() < options.corrupt:
            flipped = bytearray(data)
            flipped[int(rng.integers(len(flipped)))] ^= 1 << int(rng.integers(8))
            data = bytes(flipped)
            corrupted += 1
        sock.sendto(data, address)
    return dropped, corrupted


def _send_frames(
    sock: socket.socket, address: Address, code_set: CodebookSet, frames: np.ndarray, options: SenderOptions,
    key: bytes,
) -> list[tuple[int, int, int, int, int]]:
    """Send every frame, then the bye; one (frame id, packets, dropped, corrupted, bytes) per frame."""
    rng = np.random.default_rng(options.seed)
    stats = []
    for frame_id, indices in enumerate(frames):
        t0 = time.monotonic()
        packets = _frame_packets(indices, code_set, frame_id, options)
        dropped, corrupted = _send_packets(sock, address, packets, rng, options)
        sock.sendto(end_of_frame_datagram(key, frame_id, t0, len(packets), dropped), address)
        stats.append((frame_id, len(packets), dropped, corrupted, sum(map(len, packets))))
        time.sleep(options.interval)
    for _ in range(3):
        sock.sendto(bye_datagram(key), address)
    return stats


def _sender(
    codebook_paths: tuple[str, str | None], frames_path: str, options: SenderOptions, key: bytes,
    destination: mp.Queue, results: mp.Queue,
) -> None:
    """Process: bind, report the port, wait for the receiver's port on ``destination``, send."""
    try:
        codebook_path, network_path = codebook_paths
        code_set = load_codebooks(codebook_path).codebook_set
        if network_path is not None:
            code_set = with_context_network_file(code_set, network_path)
        frames = np.load(frames_path, allow_pickle=False)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind((HOST, 0))
            results.put(("sender_port", sock.getsockname()[1]))
            address = (HOST, int(destination.get(timeout=_STARTUP_S)))
            stats = _send_frames(sock, address, code_set, frames, options, key)
        results.put(("sender", stats))
    except Exception as error:  # report, never hang the parent
        results.put(("sender_error", f"{type(error).__name__}: {error}"))


# ---------------------------------------------------------------------- receiver
class LoopbackReceiver:
    """The receiver's state, without a socket: refuses, verifies, assembles, reports.

    Args:
        registry: the codebook versions the receiver knows.
        height, width: its BEV grid; packets for another size are refused.
        key: the run's control key (HMAC-SHA256 of the end-of-frame and bye datagrams).
        senders: the addresses datagrams are accepted from.
        truth: [F, n_q, H, W] the frames sent, to check what arrived (None: no check).
        max_incomplete: the most frames assembled at once.
    """

    def __init__(
        self, registry: CodebookRegistry, height: int, width: int, *, key: bytes, senders: Iterable[Address],
        truth: np.ndarray | None = None, max_incomplete: int = MAX_INCOMPLETE_FRAMES,
    ) -> None:
        if max_incomplete < 1:
            raise ValueError(f"max_incomplete must be >= 1, got {max_incomplete}")
        if len(key) < CONTROL_TAG_BYTES:
            raise ValueError(f"the control key must have at least {CONTROL_TAG_BYTES} bytes, got {len(key)}")
        self.registry, self.height, self.width = registry, int(height), int(width)
        self._key = bytes(key)
        self._senders = frozenset(senders)
        self._truth = truth
        self._max_incomplete = max_incomplete
        self._assemblers: dict[int, TileAssembler] = {}  # by frame id, oldest first
        self._reported: set[int] = set()
        self.reports: list[dict[str, object]] = []  # FrameReport fields, one per reported frame
        self.refusals = Refusals()
        self.finished = False  # the sender's authenticated bye arrived

    @property
    def open_frames(self) -> int:
        """Frames being assembled (packets arrived, no end of frame yet)."""
        return len(self._assemblers)

    def handle(self, data: bytes, address: Address) -> bool:
        """Take one datagram; True if it came from a sender (whatever it held)."""
        if address not in self._senders:
            self.refusals.foreign_address += 1
            return False
        if data[:4] == _END_MAGIC:
            self._end_of_frame(data)
        elif data[:4] == _BYE_MAGIC:
            self._bye(data)
        else:
            self._add_packet(data)
        return True

    def _add_packet(self, data: bytes) -> None:
        """Offer a data packet to its frame's assembler, which decodes and checks it completely
        (CRC, fingerprint in the registry, header fields, map size, frame id) before it uses
        it; a new frame's assembler is kept only if it accepted the packet."""
        # unverified: it only names the assembler that verifies the packet (or bundle)
        header = peek_bundle_header(data) if is_bundle(data) else peek_header(data)
        if header is None or header["frame_id"] in self._reported:
            self.refusals.rejected += 1
            return
        frame_id = header["frame_id"]
        assembler = self._assemblers.get(frame_id) or self._new_assembler(frame_id)
        refused_before = len(assembler.rejected)
        if assembler.add(data) and frame_id not in self._assemblers:
            self._keep(frame_id, assembler)
        self.refusals.rejected += len(assembler.rejected) - refused_before

    def _keep(self, frame_id: int, assembler: TileAssembler) -> None:
        if len(self._assemblers) >= self._max_incomplete:
            del self._assemblers[next(iter(self._assemblers))]
            self.refusals.evicted += 1
        self._assemblers[frame_id] = assembler

    def _new_assembler(self, frame_id: int) -> TileAssembler:
        return TileAssembler(self.registry, self.height, self.width, frame_id=frame_id, max_bytes=MAX_DATAGRAM)

    def _end_of_frame(self, data: bytes) -> None:
        body = _authenticated_body(self._key, data, _END.size)
        if body is None:
            self.refusals.unauthenticated_control += 1
            return
        _, frame_id, t0, _, _ = _END.unpack(body)
        if frame_id in self._reported:
            self.refusals.replayed_control += 1
            return
        assembler = self._assemblers.pop(frame_id, None) or self._new_assembler(frame_id)
        self._reported.add(frame_id)
        self.reports.append(self._frame_report(frame_id, assembler.result(), t0))

    def _frame_report(self, frame_id: int, assembly: Assembly, t0: float) -> dict[str, object]:
        if assembly.codebooks is not None:
            assembly.decode_sum()  # what a fusion stage would use
        latency_ms = (time.monotonic() - t0) * 1e3
        exact = None
        if self._truth is not None and frame_id < len(self._truth) and assembly.accepted:
            stages = np.arange(self._truth.shape[1])[:, None, None]
            expected = np.where(stages < assembly.stage_counts, self._truth[frame_id], -1)
            exact = bool(np.array_equal(assembly.prefix_indices(), expected))
        return dict(
            frame_id=frame_id, received_packets=assembly.accepted_packets, received_bytes=assembly.received_bytes,
            rejected=len(assembly.rejected), valid_fraction=assembly.valid_fraction,
            mean_stages=float(assembly.stage_counts.mean()), latency_ms=latency_ms, exact=exact, complete=True,
        )

    def _bye(self, data: bytes) -> None:
        if _authenticated_body(self._key, data, len(_BYE_MAGIC)) is None:
            self.refusals.unauthenticated_control += 1
        else:
            self.finished = True


def _receive(sock: socket.socket, state: LoopbackReceiver, deadline_s: float) -> None:
    """Feed ``state`` until the sender's bye, ``deadline_s`` seconds, or ``_IDLE_S`` without the sender."""
    now = time.monotonic()
    deadline, heard = now + deadline_s, now
    while not state.finished and now < deadline and now - heard < _IDLE_S:
        try:
            data, address = sock.recvfrom(MAX_DATAGRAM + 1)
        except TimeoutError:
            pass
        else:
            if state.handle(data, address):
                heard = time.monotonic()
        now = time.monotonic()


def _receiver(
    codebook_paths: tuple[str, str | None], height: int, width: int, truth_path: str | None, key: bytes,
    senders: mp.Queue, deadline_s: float, results: mp.Queue,
) -> None:
    """Process: bind, report the port, take the sender addresses from ``senders``, receive,
    report the frames and the refusals."""
    try:
        registry = CodebookRegistry()
        registry.add_file(codebook_paths[0], name="demo", context_network=codebook_paths[1])
        truth = np.load(truth_path, allow_pickle=False) if truth_path else None
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # the kernel may cap it
            sock.bind((HOST, 0))
            sock.settimeout(0.05)
            results.put(("receiver_port", sock.getsockname()[1]))
            state = LoopbackReceiver(registry, height, width, key=key, senders=senders.get(timeout=_STARTUP_S),
                                     truth=truth)
            _receive(sock, state, deadline_s)
        results.put(("receiver", (state.reports, state.refusals)))
    except Exception as error:
        results.put(("receiver_error", f"{type(error).__name__}: {error}"))


# -------------------------------------------------------------------------- run
def _await_ports(results: mp.Queue, processes: list[BaseProcess]) -> tuple[int, int]:
    """(sender port, receiver port), as the two processes report them, in either order."""
    ports: dict[str, int] = {}
    end = time.monotonic() + _STARTUP_S
    while len(ports) < 2:
        try:
            kind, value = results.get(timeout=0.5)
        except queue.Empty:
            if not all(process.is_alive() for process in processes):
                raise RuntimeError("a process exited during start-up") from None
            if time.monotonic() > end:
                raise RuntimeError(f"the processes did not report their ports within {_STARTUP_S:.0f} s") from None
            continue
        if kind not in ("sender_port", "receiver_port"):
            raise RuntimeError(f"{kind.removesuffix('_error')} failed to start: {value}")
        ports[kind] = int(value)
    return ports["sender_port"], ports["receiver_port"]


def _start_attacker(attacker: Attacker, target: Address) -> Future:
    """Run ``attacker(target)`` in a daemon thread; the future holds its outcome."""
    outcome: Future = Future()

    def attack() -> None:
        try:
            outcome.set_result(attacker(target))
        except BaseException as error:  # handed to the parent through the future
            outcome.set_exception(error)

    threading.Thread(target=attack, name="revqom-attacker", daemon=True).start()
    return outcome


def _collect(results: mp.Queue, processes: list[BaseProcess], timeout_s: float) -> dict[str, tuple[str, object]]:
    """The final results (or errors) of the sender and the receiver, keyed by role."""
    collected: dict[str, tuple[str, object]] = {}
    end = time.monotonic() + timeout_s
    while len(collected) < 2 and time.monotonic() < end:
        try:
            kind, value = results.get(timeout=0.5)
        except queue.Empty:
            if not any(process.is_alive() for process in processes) and results.empty():
                break
            continue
        collected[kind.removesuffix("_error")] = (kind, value)
    return collected


def _stop(processes: list[BaseProcess]) -> None:
    for process in processes:
        process.join(timeout=_STOP_S)
        if process.is_alive():
            process.terminate()
            process.join(timeout=_STOP_S)


def _exchange(
    context: BaseContext, codebook_paths: tuple[str, str | None], frames_path: str, shape: tuple[int, int],
    options: SenderOptions, verify: bool, deadline_s: float, attacker: Attacker | None,
) -> dict[str, tuple[str, object]]:
    """Start both processes, tell the receiver the sender's address, start the attacker,
    tell the sender the receiver's port, collect the results."""
    key = secrets.token_bytes(CONTROL_KEY_BYTES)
    results: mp.Queue = context.Queue()
    destination: mp.Queue = context.Queue()
    senders: mp.Queue = context.Queue()
    processes = [
        context.Process(target=_sender, args=(codebook_paths, frames_path, options, key, destination, results),
                        name="revqom-sender", daemon=True),
        context.Process(target=_receiver, args=(codebook_paths, *shape, frames_path if verify else None, key,
                                                senders, deadline_s, results),
                        name="revqom-receiver", daemon=True),
    ]
    started: list[BaseProcess] = []
    try:
        for process in processes:
            process.start()
            started.append(process)
        sender_port, receiver_port = _await_ports(results, processes)
        senders.put([(HOST, sender_port)])
        attack = _start_attacker(attacker, (HOST, receiver_port)) if attacker is not None else None
        destination.put(receiver_port)
        collected = _collect(results, processes, deadline_s + _STARTUP_S)
        if attack is not None:
            attack.result(timeout=_STOP_S)  # re-raises what the attacker raised
    finally:
        _stop(started)
    return collected


def _merge(collected: dict[str, tuple[str, object]], report: DemoReport) -> None:
    """Fill ``report`` from the sender's and the receiver's results; RuntimeError if one failed."""
    sent = collected.get("sender")
    received = collected.get("receiver")
    if sent is None or sent[0] != "sender":
        raise RuntimeError(f"sender failed: {sent[1] if sent else 'no report'}")
    if received is None or received[0] != "receiver":
        raise RuntimeError(f"receiver failed: {received[1] if received else 'no report'}")
    report.sender_ok = report.receiver_ok = True
    frame_reports, report.refusals = received[1]  # type: ignore[misc]
    by_frame = {r["frame_id"]: r for r in frame_reports}
    for frame_id, packets, dropped, corrupted, sent_bytes in sent[1]:  # type: ignore[attr-defined]
        row = FrameReport(frame_id, packets, dropped, corrupted, sent_bytes)
        for key, value in by_frame.get(frame_id, {}).items():
            setattr(row, key, value)
        report.frames.append(row)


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
    bundle_bytes: int | None = None,
    interval: float = 0.01,
    seed: int = 0,
    deadline_s: float = 30.0,
    start_method: str = "spawn",
    verify: bool = True,
    attacker: Attacker | None = None,
) -> DemoReport:
    """Send ``frames`` [F, n_q, H, W] from a sender process to a receiver process over UDP.

    Args:
        loss: probability that a packet is dropped.
        corrupt: probability that a sent packet has one bit flipped (refused by the CRC).
        max_bytes: byte budget per frame (all its packets), None for no budget.
        tile_size: tile side; None sends one whole-map message per frame.
        bundle_bytes: with tiles, send them in tile bundles (format version 3) of at most
            this many bytes; a dropped bundle loses all its tiles.
        interval: seconds the sender waits between frames.
        deadline_s: the receiver stops after this long whatever happens; the parent
            waits a little longer, then terminates the processes it started.
        verify: compare what arrived with ``frames`` (``FrameReport.exact``).
        attacker: called in a thread of this process with the receiver's (host, port)
            once it listens, while the sender starts; it must return by itself. Its
            datagrams come from another address; what was refused is in ``refusals``.

    Raises:
        ValueError: bad ``frames``, ``loss`` or ``corrupt``.
        RuntimeError: a process failed or did not report in time.
        Whatever ``attacker`` raised is raised again, after the run.
    """
    frames = np.asarray(frames)
    if frames.ndim != 4:
        raise ValueError(f"frames must be [F, n_q, H, W], got {frames.shape}")
    if not (0.0 <= loss <= 1.0 and 0.0 <= corrupt <= 1.0):
        raise ValueError("loss and corrupt are probabilities")
    height, width = frames.shape[2:]
    report = DemoReport(tiles_per_frame=len(tile_grid(height, width, tile_size)) if tile_size else 1)
    options = SenderOptions(loss=loss, corrupt=corrupt, max_bytes=max_bytes, tile_size=tile_size,
                            stages_per_packet=stages_per_packet, coding=coding, interval=interval, seed=seed,
                            bundle_bytes=bundle_bytes)
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="revqom-loopback-") as workdir:
        codebook_path = os.path.join(workdir, "codebooks.safetensors")
        frames_path = os.path.join(workdir, "frames.npy")
        save_codebooks(codebook_path, code_set, {"name": "demo"})  # codebooks and tables
        network_path = None
        if code_set.network is not None:  # its own file, bound to the codebooks
            network_path = os.path.join(workdir, "context_network.safetensors")
            save_context_network(network_path, code_set.network, codebook_fingerprint(code_set.codebooks))
        np.save(frames_path, frames.astype(np.int64), allow_pickle=False)
        collected = _exchange(mp.get_context(start_method), (codebook_path, network_path), frames_path,
                              (height, width), options, verify, deadline_s, attacker)
    report.wall_s = time.monotonic() - start
    _merge(collected, report)
    return report


def format_report(report: DemoReport) -> str:
    lines = [
        "| frame | packets | dropped | corrupted | sent B | received B | lost packets | valid % | stages | latency ms | exact |",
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
    refused = report.refusals
    lines.append(
        f"\n{s['frames_received']}/{s['frames']} frames, {s['packets']} packets ({report.tiles_per_frame} tiles/frame), "
        f"{s['dropped']} dropped, {s['corrupted']} corrupted, {s['lost_packets']} not used; "
        f"{s['sent_bytes']} bytes sent, {s['received_bytes']} received; mean valid {100 * s['mean_valid_fraction']:.1f} %; "
        f"latency median {s['median_latency_ms']:.1f} ms, max {s['max_latency_ms']:.1f} ms; wall {report.wall_s:.1f} s"
        f"\nrefused: {refused.rejected} rejected packets, "
        f"{refused.foreign_address} foreign-address datagrams, {refused.unauthenticated_control} unauthenticated "
        f"and {refused.replayed_control} replayed control datagrams; {refused.evicted} incomplete frames evicted"
    )
    return "\n".join(lines)
