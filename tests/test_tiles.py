"""Tiled packets: any subset decodes with the right validity mask; budgets; fallback to ego."""

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from revqom_plugin.bitstream import (
    FLAG_TILED,
    TILE_OVERHEAD_BYTES,
    CodebookSet,
    TileAssembler,
    assemble_tiles,
    decode_message,
    encode_frame,
    encode_tiles,
    fit_tables,
    tile_grid,
)
from revqom_plugin.deploy.synthetic_codes import blob_map
from revqom_plugin.codec import fallback_invalid
from support.wires import trained_codec, wire_of

H, W = 40, 56  # not multiples of the tile size: edge tiles are smaller


def _setup() -> tuple[CodebookSet, np.ndarray]:
    rng = np.random.default_rng(7)
    tables = fit_tables([blob_map(rng, 64, 3, H, W, foreground=0.05) for _ in range(8)], 64, 3, context=True)
    return CodebookSet(rng.standard_normal((3, 64, 16)).astype(np.float32), tables), blob_map(rng, 64, 3, H, W, 0.05)


CODE_SET, TARGET = _setup()
TILES = tile_grid(H, W, 16)
PACKETS = encode_tiles(TARGET, CODE_SET, tile_size=16, frame_id=9, agent_id=2)
STAGE_PACKETS = encode_tiles(TARGET, CODE_SET, tile_size=16, stages_per_packet=1, frame_id=9, agent_id=2)


def expected_mask(tiles: list[int]) -> np.ndarray:
    mask = np.zeros((H, W), dtype=bool)
    for t in tiles:
        r, c, h, w = TILES[t]
        mask[r : r + h, c : c + w] = True
    return mask


def test_tile_grid_covers_the_map_once() -> None:
    cover = np.zeros((H, W), dtype=int)
    for r, c, h, w in TILES:
        cover[r : r + h, c : c + w] += 1
    assert (cover == 1).all() and len(TILES) == 3 * 4
    assert tile_grid(8, 8, (8, 3)) == [(0, 0, 8, 3), (0, 3, 8, 3), (0, 6, 8, 2)]
    with pytest.raises(ValueError):
        tile_grid(8, 8, 0)


def test_all_tiles_reassemble_exactly() -> None:
    assert len(PACKETS) == len(TILES)
    for data, (r, c, h, w) in zip(PACKETS, TILES):
        assert data[5] & FLAG_TILED and len(data) >= TILE_OVERHEAD_BYTES
        message = decode_message(data, codebooks=CODE_SET)
        assert (message.row, message.col, message.tile_height, message.tile_width) == (r, c, h, w)
        assert (message.frame_id, message.agent_id, len(message.fingerprint)) == (9, 2, 8)
    assembly = assemble_tiles(reversed(PACKETS), CODE_SET, H, W)
    assert assembly.valid.all() and (assembly.stage_counts == 3).all()
    assert np.array_equal(assembly.indices, TARGET)
    assert (assembly.accepted, assembly.rejected, assembly.frame_id, assembly.agent_id) == (len(TILES), [], 9, 2)
    assert np.allclose(assembly.decode_sum(), CODE_SET.decode_sum(TARGET))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.integers(0, len(TILES) - 1), max_size=2 * len(TILES)))
def test_any_subset_of_tiles_decodes_with_the_right_mask(arrived: list[int]) -> None:
    assembly = assemble_tiles([PACKETS[t] for t in arrived], CODE_SET, H, W)
    mask = expected_mask(arrived)
    assert np.array_equal(assembly.valid, mask)
    assert np.array_equal(assembly.indices[:, mask], TARGET[:, mask])
    assert (assembly.indices[:, ~mask] == -1).all()
    assert assembly.accepted == len(set(arrived)) and assembly.duplicates == len(arrived) - len(set(arrived))
    assert assembly.rejected == []


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sets(st.integers(0, len(STAGE_PACKETS) - 1)))
def test_any_subset_of_stage_packets_gives_contiguous_stage_counts(arrived: set[int]) -> None:
    assembly = assemble_tiles([STAGE_PACKETS[i] for i in sorted(arrived, reverse=True)], CODE_SET, H, W)
    counts = np.zeros((H, W), dtype=int)
    for t in range(len(TILES)):
        r, c, h, w = TILES[t]
        stages = 0
        while stages < 3 and t * 3 + stages in arrived:
            stages += 1
        counts[r : r + h, c : c + w] = stages
    assert np.array_equal(assembly.stage_counts, counts)
    assert np.array_equal(assembly.valid, counts > 0)
    prefix = assembly.prefix_indices()
    use = np.arange(3)[:, None, None] < counts
    assert np.array_equal(prefix[use], TARGET[use]) and (prefix[~use] == -1).all()


def test_receiver_survives_garbage_and_foreign_packets() -> None:
    other = CodebookSet(CODE_SET.codebooks + 1, CODE_SET.tables)
    foreign = encode_tiles(TARGET, other, tile_size=16, frame_id=9, agent_id=2)[0]
    other_frame = encode_tiles(TARGET, CODE_SET, tile_size=16, frame_id=10, agent_id=2)[1]
    other_size = encode_tiles(TARGET[:, :32], CODE_SET, tile_size=16, frame_id=9, agent_id=2)[2]
    flipped = bytearray(PACKETS[3])
    flipped[len(flipped) // 2] ^= 0x04
    junk = [b"", b"RVQM", b"RVQM\x02" + bytes(60), bytes(100), PACKETS[4][:-3], bytes(flipped), foreign,
            other_frame, other_size, PACKETS[5] + b"\x00"]
    assembler = TileAssembler(CODE_SET, H, W, frame_id=9)
    for data in junk:
        assert assembler.add(data) is False
    assert assembler.add(PACKETS[0])
    result = assembler.result()
    assert len(result.rejected) == len(junk) and result.accepted == 1
    assert np.array_equal(result.valid, expected_mask([0]))
    inside = encode_tiles(TARGET, CODE_SET, tile_size=8, frame_id=9, agent_id=2)[0]
    assert assembler.add(inside) is False and assembler.duplicates == 1  # same data again
    overlapping = encode_tiles(TARGET, CODE_SET, tile_size=24, frame_id=9, agent_id=2)[0]
    assert assembler.add(overlapping) is False and "overlap" in assembler.rejected[-1]
    nothing = assemble_tiles([], CODE_SET, H, W)
    assert not nothing.valid.any() and nothing.indices.shape == (3, H, W)


def tile_levels(packets: list[bytes]) -> dict[int, int]:
    """tile -> stages sent, from the packets' headers."""
    levels = {}
    for data in packets:
        message = decode_message(data, codebooks=CODE_SET)
        levels[TILES.index((message.row, message.col, message.tile_height, message.tile_width))] = message.stage_stop
    return levels


def test_budget_is_respected_and_greedily_filled() -> None:
    sizes = {(t, k): len(encode_tiles(TARGET[:k], CODE_SET, tile_size=16)[t]) for t in range(len(TILES)) for k in (1, 2, 3)}
    full = sum(len(p) for p in PACKETS)
    for budget in (0, 100, 400, 1200, full // 3, full // 2, full - 1, full, 10 * full):
        packets = encode_tiles(TARGET, CODE_SET, tile_size=16, max_bytes=budget)
        used = sum(len(p) for p in packets)
        assert used <= budget
        levels = tile_levels(packets)
        assert used == sum(sizes[(t, k)] for t, k in levels.items())
        for t in range(len(TILES)):  # maximal: no tile could have taken one more stage
            level = levels.get(t, 0)
            if level < 3:
                extra = sizes[(t, level + 1)] - (sizes[(t, level)] if level else 0)
                assert used + extra > budget, (budget, t, level)
        assembly = assemble_tiles(packets, CODE_SET, H, W)
        assert np.array_equal(assembly.indices[:, assembly.valid][: 1], TARGET[:, assembly.valid][: 1])
    assert tile_levels(encode_tiles(TARGET, CODE_SET, tile_size=16, max_bytes=full)) == {t: 3 for t in range(len(TILES))}


def test_budget_sends_foreground_tiles_first() -> None:
    foreground = [int((TARGET[0, r : r + h, c : c + w] != 0).sum()) for r, c, h, w in TILES]
    first = max(range(len(TILES)), key=lambda t: (foreground[t], -t))
    alone = len(encode_tiles(TARGET[:1], CODE_SET, tile_size=16)[first])
    packets = encode_tiles(TARGET, CODE_SET, tile_size=16, max_bytes=alone)
    assert tile_levels(packets) == {first: 1}
    stage_packets = encode_tiles(TARGET, CODE_SET, tile_size=16, stages_per_packet=1, max_bytes=alone)
    assert tile_levels(stage_packets) == {first: 1}
    full = sum(len(p) for p in STAGE_PACKETS)
    half = encode_tiles(TARGET, CODE_SET, tile_size=16, stages_per_packet=1, max_bytes=full // 2)
    assert sum(len(p) for p in half) <= full // 2
    counts = assemble_tiles(half, CODE_SET, H, W).stage_counts
    assert counts.max() >= 1 and np.array_equal(assemble_tiles(STAGE_PACKETS, CODE_SET, H, W).indices, TARGET)


def test_tile_by_tile_fill_sends_the_most_important_tiles_at_full_depth() -> None:
    fixed = dict(tile_size=16, coding="fixed")  # bit-packed: a tile's bytes depend on its size only
    full = {t: len(p) for t, p in enumerate(encode_tiles(TARGET, CODE_SET, **fixed))}
    priority = np.zeros((H, W))
    ranked = [5, 0, 9]  # tiles chosen by the sender's own priority, not by the codes
    for rank, t in enumerate(ranked):
        r, c, h, w = TILES[t]
        priority[r : r + h, c : c + w] = 10.0 - rank
    budget = full[5] + full[0] + full[9] // 2  # two whole tiles, then only part of the third's
    packets = encode_tiles(TARGET, CODE_SET, **fixed, max_bytes=budget, fill="tiles", priority=priority)
    levels = tile_levels(packets)
    assert sum(map(len, packets)) <= budget
    assert levels[5] == levels[0] == 3 and 1 <= levels[9] < 3  # the most important tiles at full depth first
    assert set(levels) == {5, 0, 9}  # no whole-depth room left for any other tile's first stage
    stage_first = tile_levels(encode_tiles(TARGET, CODE_SET, **fixed, max_bytes=budget, priority=priority))
    assert set(ranked) <= set(stage_first) and len(stage_first) > 3  # the same bytes spread over more tiles
    assembly = assemble_tiles(packets, CODE_SET, H, W)
    for t in (5, 0):
        r, c, h, w = TILES[t]
        assert np.array_equal(assembly.indices[:, r : r + h, c : c + w], TARGET[:, r : r + h, c : c + w])
    groups = encode_tiles(TARGET, CODE_SET, **fixed, stages_per_packet=1, max_bytes=budget, fill="tiles",
                          priority=priority)
    assert sum(map(len, groups)) <= budget and tile_levels(groups)[5] == 3


def test_map_fill_sends_the_largest_whole_map_prefix_that_fits_else_tiles() -> None:
    prefixes = [encode_frame(TARGET, CODE_SET, num_stages=k) for k in (1, 2, 3)]
    for budget, stages in ((len(prefixes[2]), 3), (len(prefixes[2]) - 1, 2), (len(prefixes[0]), 1)):
        packets = encode_tiles(TARGET, CODE_SET, tile_size=16, max_bytes=budget, fill="map")
        assert packets == [prefixes[stages - 1]]  # one whole-map message, not tiled
        assembly = assemble_tiles(packets, CODE_SET, H, W)
        assert assembly.valid.all() and np.array_equal(assembly.prefix_indices()[:stages], TARGET[:stages])
        assert (assembly.stage_counts == stages).all()
    small = len(prefixes[0]) - 1  # not even stage 0 of the map: the stages fill over tiles
    assert encode_tiles(TARGET, CODE_SET, tile_size=16, max_bytes=small, fill="map") == \
        encode_tiles(TARGET, CODE_SET, tile_size=16, max_bytes=small, fill="stages")


def test_budget_options_are_checked() -> None:
    with pytest.raises(ValueError, match="fill"):
        encode_tiles(TARGET, CODE_SET, tile_size=16, max_bytes=1000, fill="pixels")
    for bad in (np.ones((H, W + 1)), -np.ones((H, W)), np.full((H, W), np.nan)):
        with pytest.raises(ValueError, match="priority"):
            encode_tiles(TARGET, CODE_SET, tile_size=16, max_bytes=1000, priority=bad)


def test_fallback_to_ego_or_zeros() -> None:
    ego = torch.randn(4, 3, 5)
    collaborators = torch.randn(2, 4, 3, 5)
    valid = torch.zeros(2, 3, 5, dtype=torch.bool)
    valid[0, :, :2] = True
    out = fallback_invalid(collaborators, valid, ego)
    assert torch.equal(out[0, :, :, :2], collaborators[0, :, :, :2])
    assert torch.equal(out[0, :, :, 2:], ego[:, :, 2:]) and torch.equal(out[1], ego)
    zeros = fallback_invalid(collaborators, valid, fallback="zeros")
    assert torch.equal(zeros[1], torch.zeros(4, 3, 5)) and torch.equal(zeros[0, :, :, :2], collaborators[0, :, :, :2])
    per_row = torch.randn(2, 4, 3, 5)  # each collaborator's own sample's ego
    rows = fallback_invalid(collaborators, valid, per_row)
    assert torch.equal(rows[1], per_row[1]) and torch.equal(rows[0, :, :, 2:], per_row[0, :, :, 2:])
    with pytest.raises(ValueError, match="ego"):
        fallback_invalid(collaborators, valid)
    with pytest.raises(ValueError, match="valid"):
        fallback_invalid(collaborators, valid[:, :2], ego)


@torch.no_grad()
def test_codec_decompress_tiles_matches_full_decode_where_valid() -> None:
    codec, x = trained_codec((2, 20, 12), channels=16, reduction=2, codebook_size=16, num_stages=2)
    wire_of(codec).fit_entropy_tables(codec.encode(x), context=True)
    reference = wire_of(codec).decompress(wire_of(codec).compress(x))
    packets = wire_of(codec).compress_tiles(x, tile_size=8, frame_id=3)
    assert len(packets) == 2 and len(packets[0]) == 3 * 2
    complete, complete_valid, _ = wire_of(codec).decompress_tiles(packets[1], 20, 12)
    assert complete_valid.all() and torch.equal(complete[0], reference[1])  # bit-exact when all arrived
    features, valid, assembly = wire_of(codec).decompress_tiles(packets[1][::2], 20, 12)
    assert features.shape == (1, 16, 20, 12) and valid.shape == (1, 20, 12)
    mask = valid[0]
    assert 0 < int(mask.sum()) < 240 and assembly.agent_id == 1
    # The decoder's GroupNorm normalizes over the map: with its statistics taken over the
    # received pixels only, those pixels stay close to the full decode (measured ~5 %
    # relative error with half the tiles); zero vectors at the lost pixels would give ~18 %.
    z_q = codec.quantizer.decode_partial(torch.from_numpy(assembly.indices)[None],
                                         torch.from_numpy(assembly.stage_counts)[None])
    unmasked = codec.decoder(z_q)

    def relative(y: torch.Tensor) -> float:
        return float((y[0][:, mask] - reference[1][:, mask]).norm() / reference[1][:, mask].norm())

    assert relative(features) < 0.15 and relative(features) < relative(unmasked)
    fused = fallback_invalid(features, valid, ego=reference[0])
    assert torch.equal(fused[0][:, ~mask], reference[0][:, ~mask])
    none, none_valid, _ = wire_of(codec).decompress_tiles([], 20, 12)
    assert not none_valid.any() and bool(torch.isfinite(none).all())
