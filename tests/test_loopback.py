"""The loopback demo: a sender and a receiver process exchanging tile packets over UDP."""

import json
import secrets
import socket
import struct
import time

import numpy as np
import pytest

from support.context_networks import K, N_Q, structured_maps, trained_network

from revqom_plugin.bitstream import CodebookRegistry, CodebookSet, encode_tiles, fit_tables
from revqom_plugin.deploy.loopback import (
    HOST,
    LoopbackReceiver,
    bye_datagram,
    end_of_frame_datagram,
    format_report,
    run_loopback,
)
from revqom_plugin.deploy.synthetic_codes import blob_map

SIZE, TILE = 64, 16
TILES = (SIZE // TILE) ** 2
SENDER = (HOST, 40000)  # the address a LoopbackReceiver under test trusts
_FRAME_ID_OFFSET = 24  # of the u32 frame id in a v2 header (docs/bitstream.md)


def _code_set_and_frames(count: int, seed: int = 0) -> tuple[CodebookSet, np.ndarray]:
    rng = np.random.default_rng(seed)
    code_set = CodebookSet(rng.standard_normal((3, 64, 16)).astype(np.float32),
                           fit_tables([blob_map(rng, height=SIZE, width=SIZE) for _ in range(4)], 64, 3, context=True))
    return code_set, np.stack([blob_map(rng, height=SIZE, width=SIZE) for _ in range(count)])


def _tiles(indices: np.ndarray, code_set: CodebookSet, frame_id: int) -> list[bytes]:
    return encode_tiles(indices, code_set, tile_size=TILE, frame_id=frame_id, agent_id=1)


def _forged_datagrams(code_set: CodebookSet, frames: np.ndarray) -> dict[str, list[bytes]]:
    """Every attack on the receiver, by kind; none carries the run's key."""
    real = _tiles(frames[0], code_set, 0)[0]
    headers = []  # valid magic, version and flags, 47 bytes, fresh frame ids, no valid CRC
    for fresh_id in range(1000, 1070):
        header = bytearray(real[:47])
        header[_FRAME_ID_OFFSET:_FRAME_ID_OFFSET + 4] = struct.pack("<I", fresh_id)
        headers.append(bytes(header))
    absurd_t0 = time.monotonic() - 1000.0  # a latency of 1,000,000 ms if believed
    ends = []  # the unsigned 24-byte layout, and the signed layout's length with a random tag
    for frame_id in range(len(frames)):
        body = struct.pack("<4sIdII", b"RVQE", frame_id, absurd_t0, 1, 0)
        ends += [body, body + secrets.token_bytes(16)]
    zeros = np.zeros_like(frames[0])  # valid CRC and codebooks, but not what the sender sent
    valid_crc = [data for frame_id in range(len(frames)) for data in _tiles(zeros, code_set, frame_id)[:2]]
    return {"headers": headers, "byes": [b"RVQB", b"RVQB" + secrets.token_bytes(16)], "ends": ends,
            "valid_crc": valid_crc}


class _Attacker:
    """Sends the forged datagrams from its own socket while the clean sender runs."""

    def __init__(self, datagrams: dict[str, list[bytes]]) -> None:
        self.datagrams = [data for kind in ("headers", "byes", "ends", "valid_crc") for data in datagrams[kind]]
        self.sent = 0

    def __call__(self, target: tuple[str, int]) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind((HOST, 0))
            for data in self.datagrams:
                sock.sendto(data, target)
                self.sent += 1
                if self.sent % 8 == 0:
                    time.sleep(0.001)  # spread over the sender's first frames


def test_loopback_demo_with_loss() -> None:
    code_set, frames = _code_set_and_frames(4)
    report = run_loopback(code_set, frames, loss=0.3, corrupt=0.1, tile_size=TILE, interval=0.005, seed=1,
                          deadline_s=20.0)
    summary = report.summary()
    assert summary["frames"] == 4 and summary["frames_received"] == 4 and report.tiles_per_frame == TILES
    assert summary["dropped"] > 0 and summary["lost_packets"] >= summary["dropped"]
    for frame in report.frames:
        assert frame.exact is not False  # what arrived is exactly what was sent
        assert frame.received_packets == frame.packets - frame.dropped - frame.corrupted
        assert frame.latency_ms is not None and frame.latency_ms < 5000
    # the CRC caught every flipped bit (one in the magic M may make it an unsigned end of frame E)
    assert summary["rejected"] + summary["unauthenticated_control"] == summary["corrupted"] > 0
    assert "frames" in format_report(report)


def test_loopback_demo_with_tile_bundles() -> None:
    code_set, frames = _code_set_and_frames(4, seed=2)
    report = run_loopback(code_set, frames, loss=0.3, tile_size=TILE, bundle_bytes=1400, coding="fixed",
                          interval=0.005, seed=3, deadline_s=20.0)
    summary = report.summary()
    assert summary["frames"] == 4 and summary["frames_received"] == 4 and summary["dropped"] > 0
    tiles = encode_tiles(frames[0], code_set, tile_size=TILE, coding="fixed", frame_id=0, agent_id=1)
    for frame in report.frames:
        assert frame.exact is not False and 1 < frame.packets < TILES  # a few bundles, not one packet per tile
        assert frame.received_packets == frame.packets - frame.dropped
        assert frame.sent_bytes < sum(map(len, tiles))  # the same tiles in fewer bytes
        assert frame.valid_fraction < 1.0 or frame.dropped == 0  # a dropped bundle loses its tiles
    assert summary["rejected"] == 0


def test_loopback_with_network_coded_messages() -> None:
    """Both processes load the learned context network from its own file and agree on it."""
    network = trained_network()[1]
    maps = structured_maps(4, seed=8, height=16, width=16)
    tables = fit_tables(list(structured_maps(4, seed=9, height=16, width=16)), K, N_Q, context=True)
    code_set = CodebookSet(np.random.default_rng(0).standard_normal((N_Q, K, 4)).astype(np.float32), tables, network)
    report = run_loopback(code_set, maps[:3], loss=0.0, tile_size=8, coding="network", interval=0.005, seed=4,
                          deadline_s=20.0)
    summary = report.summary()
    assert summary["frames_received"] == 3 and summary["rejected"] == 0
    for frame in report.frames:
        assert frame.exact is True and frame.valid_fraction == 1.0
        fixed = encode_tiles(maps[frame.frame_id], code_set, tile_size=8, coding="fixed")
        assert frame.sent_bytes < sum(map(len, fixed))


def test_loopback_cli_fits_a_network_for_the_network_coding(tmp_path) -> None:
    from revqom_plugin.deploy import loopback_demo

    out = tmp_path / "report.json"
    assert loopback_demo.main(["--coding", "network", "--source", "random", "--network_steps", "2", "--frames", "2",
                               "--height", "16", "--width", "16", "--codebook_size", "16", "--tile_size", "8",
                               "--loss", "0", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["summary"]["frames_received"] == 2 and all(f["exact"] for f in report["frames"])
    with pytest.raises(SystemExit):
        loopback_demo.main(["--coding", "network", "--network_steps", "0"])


def test_loopback_survives_a_concurrent_attacker() -> None:
    code_set, frames = _code_set_and_frames(30)
    attacker = _Attacker(_forged_datagrams(code_set, frames))
    report = run_loopback(code_set, frames, loss=0.0, tile_size=TILE, interval=0.005, seed=2, deadline_s=20.0,
                          attacker=attacker)
    completed = [f for f in report.frames if f.complete and f.received_packets == f.packets == TILES]
    assert len(completed) >= 0.95 * len(frames)
    assert all(f.exact for f in completed)  # no forged tile got in
    summary = report.summary()
    assert summary["max_latency_ms"] < 5000
    assert attacker.sent == len(attacker.datagrams) > 64
    assert summary["foreign_address"] == attacker.sent
    assert summary["rejected"] == summary["unauthenticated_control"] == summary["evicted"] == 0
    assert f"{attacker.sent} foreign-address datagrams" in format_report(report)


def test_receiver_verifies_spoofed_datagrams_before_they_change_state() -> None:
    """An attacker that forges the sender's address too: still nothing forged gets in."""
    code_set, frames = _code_set_and_frames(20)
    registry = CodebookRegistry()
    registry.add("demo", code_set)
    key = secrets.token_bytes(32)
    receiver = LoopbackReceiver(registry, SIZE, SIZE, key=key, senders=[SENDER], truth=frames)
    refusals = receiver.refusals
    forged = _forged_datagrams(code_set, frames)
    other_codebooks, _ = _code_set_and_frames(1, seed=1)
    refused_packets = {
        "forged headers": forged["headers"],
        "unknown codebooks": _tiles(frames[0], other_codebooks, 0)[:3],
        "another map size": _tiles(frames[0][:, :32, :32], code_set, 0)[:3],  # valid CRC and codebooks
    }
    for kind, datagrams in refused_packets.items():
        before = refusals.rejected
        for data in datagrams:
            assert receiver.handle(data, SENDER)
        assert refusals.rejected - before == len(datagrams), kind
    for data in forged["byes"]:
        receiver.handle(data, SENDER)
    assert receiver.open_frames == 0 and not receiver.finished and not receiver.reports

    for frame_id, indices in enumerate(frames):
        for data in forged["ends"][2 * frame_id : 2 * frame_id + 2]:
            receiver.handle(data, SENDER)  # before the frame's packets: would cut it short
        tiles = _tiles(indices, code_set, frame_id)
        receiver.handle(tiles[0], SENDER)
        flipped = bytearray(tiles[1])
        flipped[-5] ^= 1  # the last payload byte: the CRC no longer matches
        receiver.handle(bytes(flipped), SENDER)  # refused by the open frame's assembler
        for data in tiles[1:]:
            receiver.handle(data, SENDER)
        receiver.handle(end_of_frame_datagram(key, frame_id, time.monotonic(), TILES, 0), SENDER)
    assert [r["frame_id"] for r in receiver.reports] == list(range(len(frames)))
    assert all(r["exact"] and r["received_packets"] == TILES and r["latency_ms"] < 5000 for r in receiver.reports)

    receiver.handle(end_of_frame_datagram(key, 3, time.monotonic() - 1000.0, TILES, 0), SENDER)  # replayed
    receiver.handle(_tiles(frames[3], code_set, 3)[0], SENDER)  # late
    assert not receiver.handle(_tiles(frames[0], code_set, 50)[0], (HOST, 40001))  # another port
    assert len(receiver.reports) == len(frames) and receiver.open_frames == 0
    assert refusals.rejected == sum(map(len, refused_packets.values())) + len(frames) + 1
    assert refusals.unauthenticated_control == len(forged["byes"]) + len(forged["ends"])
    assert (refusals.replayed_control, refusals.foreign_address, refusals.evicted) == (1, 1, 0)
    receiver.handle(bye_datagram(key), SENDER)
    assert receiver.finished


def test_receiver_evicts_the_oldest_incomplete_frame() -> None:
    code_set, frames = _code_set_and_frames(1)
    registry = CodebookRegistry()
    registry.add("demo", code_set)
    key = secrets.token_bytes(32)
    receiver = LoopbackReceiver(registry, SIZE, SIZE, key=key, senders=[SENDER], max_incomplete=4)
    for frame_id in range(6):  # one tile each, no end of frame
        receiver.handle(_tiles(frames[0], code_set, frame_id)[0], SENDER)
    assert receiver.open_frames == 4 and receiver.refusals.evicted == 2
    for frame_id in (0, 5):
        receiver.handle(end_of_frame_datagram(key, frame_id, time.monotonic(), TILES, 0), SENDER)
    assert [(r["frame_id"], r["received_packets"]) for r in receiver.reports] == [(0, 0), (5, 1)]
    receiver.handle(_tiles(frames[0], code_set, 6)[0], SENDER)  # new frames are still taken
    assert receiver.open_frames == 4 and receiver.refusals.evicted == 2 and receiver.refusals.rejected == 0


@pytest.mark.parametrize(("key", "max_incomplete"), [(b"short", 64), (bytes(32), 0)])
def test_receiver_refuses_bad_settings(key: bytes, max_incomplete: int) -> None:
    with pytest.raises(ValueError):
        LoopbackReceiver(CodebookRegistry(), SIZE, SIZE, key=key, senders=[SENDER], max_incomplete=max_incomplete)
