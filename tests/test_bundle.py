"""Tile bundles (format version 3): the same tiles as version-2 packets in fewer bytes, and
forged or damaged bundles refused with typed errors, never half-read."""

import struct
import zlib

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from revqom_plugin.bitstream import (
    TILE_OVERHEAD_BYTES,
    CodebookSet,
    CorruptMessageError,
    InconsistentMessageError,
    MessageError,
    MessageTooLargeError,
    TruncatedMessageError,
    UnsupportedVersionError,
    assemble_tiles,
    encode_tiles,
    fit_tables,
)
from revqom_plugin.bitstream.bundle import (
    BUNDLE_HEADER_BYTES,
    BUNDLE_OVERHEAD_BYTES,
    RECORD_BYTES,
    bundle_packets,
    decode_bundle,
    is_bundle,
)
from revqom_plugin.codec import Link, transmit
from revqom_plugin.deploy.synthetic_codes import blob_map
from revqom_plugin.errors import UsageError
from support.wires import trained_codec, wire_of

H, W = 40, 56  # not multiples of the tile size: edge tiles are smaller
TILE = 8


def _setup() -> tuple[CodebookSet, np.ndarray]:
    rng = np.random.default_rng(11)
    tables = fit_tables([blob_map(rng, 64, 3, H, W, foreground=0.05) for _ in range(8)], 64, 3, context=True)
    return CodebookSet(rng.standard_normal((3, 64, 16)).astype(np.float32), tables), blob_map(rng, 64, 3, H, W, 0.05)


CODE_SET, TARGET = _setup()


@pytest.mark.parametrize("coding", ["fixed", "entropy", "context", "auto"])
def test_bundles_carry_exactly_the_tiles_of_the_packets_in_fewer_bytes(coding: str) -> None:
    packets = encode_tiles(TARGET, CODE_SET, tile_size=TILE, coding=coding, frame_id=5, agent_id=3)
    bundles = bundle_packets(packets, TILE, 1400)
    assert all(is_bundle(b) and len(b) <= 1400 for b in bundles) and not any(is_bundle(p) for p in packets)
    saved = len(packets) * TILE_OVERHEAD_BYTES - len(packets) * RECORD_BYTES - len(bundles) * BUNDLE_OVERHEAD_BYTES
    assert sum(map(len, packets)) - sum(map(len, bundles)) == saved > 0
    tiles = [m for b in bundles for m in decode_bundle(b, codebooks=CODE_SET)]
    assert len(tiles) == len(packets) and {(m.frame_id, m.agent_id) for m in tiles} == {(5, 3)}
    whole = assemble_tiles(bundles, CODE_SET, H, W)
    assert np.array_equal(whole.indices, TARGET) and whole.valid.all()
    assert (whole.accepted, whole.received_bytes, whole.rejected) == (len(packets), sum(map(len, bundles)), [])


def test_encode_tiles_in_bundles_keeps_the_budget_and_carries_more_pixels() -> None:
    for budget in (600, 1500, 3000):
        packets = encode_tiles(TARGET, CODE_SET, tile_size=TILE, coding="fixed", max_bytes=budget)
        bundles = encode_tiles(TARGET, CODE_SET, tile_size=TILE, coding="fixed", max_bytes=budget, bundle_bytes=1000)
        assert sum(map(len, bundles)) <= budget and all(len(b) <= 1000 for b in bundles)
        plain, bundled = assemble_tiles(packets, CODE_SET, H, W), assemble_tiles(bundles, CODE_SET, H, W)
        assert bundled.stage_counts.sum() > plain.stage_counts.sum()
        received = bundled.prefix_indices()
        assert np.array_equal(received[received >= 0], TARGET[received >= 0])  # what arrived is exact
    assert encode_tiles(TARGET, CODE_SET, tile_size=TILE, max_bytes=BUNDLE_OVERHEAD_BYTES, bundle_bytes=1000) == []
    with pytest.raises(ValueError, match="bundle_bytes"):
        encode_tiles(TARGET, CODE_SET, tile_size=TILE, bundle_bytes=0)
    with pytest.raises(ValueError, match="does not fit a bundle"):
        encode_tiles(TARGET, CODE_SET, tile_size=TILE, coding="fixed", bundle_bytes=BUNDLE_OVERHEAD_BYTES + 8)


def test_bundle_packets_refuses_packets_it_cannot_bundle() -> None:
    packets = encode_tiles(TARGET, CODE_SET, tile_size=TILE, frame_id=1)
    other_frame = encode_tiles(TARGET, CODE_SET, tile_size=TILE, frame_id=2)
    with pytest.raises(ValueError, match="one frame"):
        bundle_packets([packets[0], other_frame[1]], TILE, 1400)
    with pytest.raises(ValueError, match="not on the 16x16 grid"):
        bundle_packets(packets[1:2], 16, 1400)  # the tile at column 8 is not on a 16-pixel grid
    with pytest.raises(ValueError, match="version-2 tile packets"):
        bundle_packets([b"RVQM" + bytes(60)], TILE, 1400)


def _forge(bundle: bytes, offset: int, fmt: str, value: int) -> bytes:
    """``bundle`` with one field rewritten and its CRC recomputed (a forger's bundle, not noise)."""
    body = bytearray(bundle[:-4])
    struct.pack_into(fmt, body, offset, value)
    return bytes(body) + struct.pack("<I", zlib.crc32(body))


BUNDLE = bundle_packets(encode_tiles(TARGET, CODE_SET, tile_size=TILE, coding="context"), TILE, 1400)[0]
RECORDS = struct.unpack_from("<H", BUNDLE, BUNDLE_HEADER_BYTES - 2)[0]


@pytest.mark.parametrize("offset, fmt, value, error, match", [
    (4, "<B", 4, UnsupportedVersionError, "not a tile bundle"),
    (5, "<B", 0, InconsistentMessageError, "bits per index"),
    (6, "<B", 2, InconsistentMessageError, "exceed n_q"),  # a record carries stages 0-2
    (13, "<H", 0, InconsistentMessageError, "zero-sized"),
    (BUNDLE_HEADER_BYTES - 2, "<H", 0, InconsistentMessageError, "zero-sized"),
    (BUNDLE_HEADER_BYTES - 2, "<H", 0xFFFF, TruncatedMessageError, "record bundle"),
    (BUNDLE_HEADER_BYTES, "<H", 999, InconsistentMessageError, "beyond the 5x7 grid"),
    (BUNDLE_HEADER_BYTES + 2, "<B", 0x04, UnsupportedVersionError, "record flags"),
    (BUNDLE_HEADER_BYTES + 2, "<B", 0x02, InconsistentMessageError, "context-model flag without"),
    (BUNDLE_HEADER_BYTES + 4, "<B", 0, InconsistentMessageError, "zero-sized"),
    (BUNDLE_HEADER_BYTES + 5, "<H", 3, TruncatedMessageError, "declares"),
])
def test_forged_bundles_are_refused_with_typed_errors(offset: int, fmt: str, value: int, error: type,
                                                      match: str) -> None:
    with pytest.raises(error, match=match):
        decode_bundle(_forge(BUNDLE, offset, fmt, value), codebooks=CODE_SET)
    assembler_result = assemble_tiles([_forge(BUNDLE, offset, fmt, value)], CODE_SET, H, W)
    assert assembler_result.accepted == 0 and len(assembler_result.rejected) == 1


def test_damaged_truncated_and_oversized_bundles_are_refused() -> None:
    assert RECORDS > 1
    with pytest.raises(CorruptMessageError, match="CRC"):
        decode_bundle(BUNDLE[:-5] + bytes([BUNDLE[-5] ^ 1]) + BUNDLE[-4:], codebooks=CODE_SET)
    with pytest.raises(TruncatedMessageError):
        decode_bundle(BUNDLE[:-1], codebooks=CODE_SET)
    with pytest.raises(TruncatedMessageError):
        decode_bundle(BUNDLE[:20], codebooks=CODE_SET)
    with pytest.raises(CorruptMessageError, match="unexpected bytes"):
        decode_bundle(BUNDLE + b"\0", codebooks=CODE_SET)
    with pytest.raises(MessageTooLargeError, match="symbols"):
        decode_bundle(BUNDLE, codebooks=CODE_SET, max_symbols=3 * TILE * TILE)  # the second tile is over it
    with pytest.raises(MessageTooLargeError, match="exceeds the limit"):
        decode_bundle(BUNDLE, max_bytes=len(BUNDLE) - 1, codebooks=CODE_SET)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, len(BUNDLE) - 5), st.integers(1, 255))
def test_any_forged_byte_is_refused_or_decodes_in_range(position: int, flip: int) -> None:
    """A byte changed by a forger who fixes the CRC: a typed error, or tiles of valid codes."""
    body = bytearray(BUNDLE[:-4])
    body[position] ^= flip
    forged = bytes(body) + struct.pack("<I", zlib.crc32(body))
    try:
        tiles = decode_bundle(forged, codebooks=CODE_SET, max_symbols=3 * H * W)
    except MessageError:
        return
    assert all(0 <= m.indices.min() and m.indices.max() < 64 for m in tiles)


def test_duplicate_and_overlapping_records_are_counted_and_the_rest_is_used() -> None:
    packets = encode_tiles(TARGET, CODE_SET, tile_size=TILE, coding="fixed")
    stage0 = encode_tiles(TARGET, CODE_SET, tile_size=TILE, coding="fixed", num_stages=1)
    changed = encode_tiles((TARGET + 1) % 64, CODE_SET, tile_size=TILE, coding="fixed")
    bundle = bundle_packets([packets[0], packets[1]], TILE, 1400)[0]
    again = bundle_packets([stage0[1], packets[2]], TILE, 1400)[0]  # tile 1's stage 0 again, and tile 2
    forged = bundle_packets([changed[0], changed[3]], TILE, 1400)[0]  # other codes for tile 0, and tile 3
    result = assemble_tiles([bundle, again, forged], CODE_SET, H, W)
    assert (result.accepted, result.duplicates, result.rejected) == (4, 1, ["overlaps data already received"])
    assert result.valid[:TILE, : 4 * TILE].all() and not result.valid[:TILE, 4 * TILE :].any()
    assert np.array_equal(result.indices[:, :TILE, : 3 * TILE], TARGET[:, :TILE, : 3 * TILE])
    assert np.array_equal(result.indices[:, :TILE, 3 * TILE : 4 * TILE], changed_tile(3))


def changed_tile(index: int) -> np.ndarray:
    return ((TARGET + 1) % 64)[:, :TILE, index * TILE : (index + 1) * TILE]


def test_a_link_with_bundles_loses_whole_bundles_and_refuses_bad_options() -> None:
    codec, _ = trained_codec(codebook_size=16, num_stages=2)
    wire = wire_of(codec)
    features = torch.randn(3, codec.channels, 32, 32)
    budget = Link(coding="fixed", max_bytes=1200, tile_size=4, priority="features")
    plain, bundled = transmit(wire, features, budget), transmit(wire, features, Link(**{**budget.to_dict(),
                                                                                      "bundle_bytes": 600}))
    assert bundled.packets_sent < plain.packets_sent and max(bundled.sent_bytes.values()) <= 1200
    assert bundled.valid.sum() > plain.valid.sum()
    lossy = transmit(wire, features, Link(tile_loss=0.5, tile_size=4, bundle_bytes=300, seed=3))
    assert 0 < lossy.packets_lost < lossy.packets_sent and not lossy.valid[1:].all()
    with pytest.raises(UsageError, match="needs tiles"):
        Link(coding="fixed", bundle_bytes=1400)
    with pytest.raises(UsageError, match="overhead"):
        Link(max_bytes=1000, bundle_bytes=BUNDLE_OVERHEAD_BYTES)
    assert Link(max_bytes=1000, bundle_bytes=1400).version == 3
