"""The learned context network in messages: its flag, the fingerprint that covers it, whole
maps, prefixes, tiles and bundles, forged headers, the codec's wire and the link."""

from __future__ import annotations

import dataclasses
import struct

import numpy as np
import pytest
import torch

from support.byte_mutations import refix_crc
from support.context_networks import H, K, N_Q, W, structured_maps, trained_network

from revqom_plugin.bitstream import (
    FLAG_CONTEXT,
    FLAG_ENTROPY,
    FLAG_NETWORK,
    CodebookMismatchError,
    CodebookRegistry,
    CodebookSet,
    ContextNetwork,
    InconsistentMessageError,
    UnsupportedVersionError,
    assemble_tiles,
    codebook_fingerprint,
    codebook_set_fingerprint,
    decode_message,
    encode_frame,
    encode_tiles,
    fit_tables,
    save_context_network,
)
from revqom_plugin.bitstream.context_network import IntegerLayer
from revqom_plugin.codec import CodecWire, Link, ReVQomCodec, transmit


def first_two_stages() -> ContextNetwork:
    """The trained network of stages 0 and 1 only."""
    network = trained_network()[1]
    return dataclasses.replace(network, stages=network.stages[:2])


@pytest.fixture(scope="module")
def code_set() -> CodebookSet:
    """Codebooks [3, 16, 4] with context tables and the trained network."""
    books = np.random.default_rng(0).standard_normal((N_Q, K, 4)).astype(np.float32)
    tables = fit_tables(list(structured_maps(8, seed=1)), K, N_Q, context=True)
    return CodebookSet(books, tables, trained_network()[1])


def test_network_coded_messages_round_trip_and_beat_the_tables(code_set: CodebookSet) -> None:
    indices = structured_maps(1, seed=7)[0]
    network = encode_frame(indices, code_set, coding="network", frame_id=4, agent_id=2)
    message = decode_message(network, codebooks=code_set)
    assert message.network_model and message.entropy_coded and not message.context_model
    assert network[5] == FLAG_ENTROPY | FLAG_NETWORK
    assert np.array_equal(message.indices, indices) and (message.frame_id, message.agent_id) == (4, 2)
    context = encode_frame(indices, code_set, coding="context")
    assert len(network) < len(context) < len(encode_frame(indices, code_set, coding="fixed"))
    assert encode_frame(indices, code_set, coding="auto", frame_id=4, agent_id=2) == network  # the smallest
    for stages in (1, 2):
        prefix = decode_message(encode_frame(indices, code_set, coding="network", num_stages=stages), codebooks=code_set)
        assert prefix.network_model and np.array_equal(prefix.indices, indices[:stages])
    budget = decode_message(encode_frame(indices, code_set, coding="network", max_bytes=len(network) - 1),
                            codebooks=code_set)
    assert budget.num_stages == 2  # the largest prefix under the budget


def test_a_sender_trying_prefixes_computes_each_stage_s_frequencies_once(code_set: CodebookSet,
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    network = trained_network()[1]
    indices = structured_maps(1, seed=11)[0]
    whole = [network.frequencies(indices[s], network.earlier_features(indices, s), s) for s in range(N_Q)]
    computed = []
    original = ContextNetwork.frequencies
    monkeypatch.setattr(ContextNetwork, "frequencies",
                        lambda self, current, earlier, stage, rows=None:  # a whole map's, not a receiver's row
                        (rows is None and computed.append(stage)) or original(self, current, earlier, stage, rows))
    stage0 = encode_frame(indices, code_set, coding="network", num_stages=1)
    assert computed == [0]
    data = encode_frame(indices, code_set, coding="network", max_bytes=len(stage0))  # tries 3 stages, then fewer
    assert decode_message(data, codebooks=code_set).num_stages < N_Q and len(data) <= len(stage0)
    assert sorted(computed) == [0, 1, 2]  # each stage once: stage 0 remembered from the first message
    assert len(encode_frame(indices, code_set, coding="network")) > len(stage0) and sorted(computed) == [0, 1, 2]
    bits = network.code_length_bits(indices)  # the measurement of a map's prefixes shares them too
    assert sorted(computed) == [0, 1, 2] and bits.shape == (N_Q,)
    for stage in range(N_Q):
        remembered = network.map_frequencies(indices, stage)
        assert np.array_equal(remembered, whole[stage]) and not remembered.flags.writeable
    other = indices.copy()
    other[1, 0, 0] = (other[1, 0, 0] + 1) % K  # stage 1 differs: stage 0's frequencies stand, not stage 1's or 2's
    network.map_frequencies(other, 0)
    assert sorted(computed) == [0, 1, 2]
    network.map_frequencies(other, 2)
    assert sorted(computed) == [0, 1, 2, 2]


def test_auto_uses_the_tables_where_they_win(code_set: CodebookSet) -> None:
    noise = np.random.default_rng(3).integers(0, K, (N_Q, H, W))
    chosen = encode_frame(noise, code_set, coding="auto")
    candidates = [encode_frame(noise, code_set, coding=c) for c in ("fixed", "entropy", "context", "network")]
    assert len(chosen) == min(map(len, candidates))
    assert np.array_equal(decode_message(chosen, codebooks=code_set).indices, noise)


def test_the_fingerprint_covers_the_network(code_set: CodebookSet) -> None:
    without = code_set.with_network(None)
    assert without.fingerprint == codebook_set_fingerprint(code_set.codebooks, code_set.tables)  # as before networks
    assert code_set.fingerprint == codebook_set_fingerprint(code_set.codebooks, code_set.tables, code_set.network)
    assert code_set.fingerprint != without.fingerprint
    bare = CodebookSet(code_set.codebooks, None, code_set.network)
    assert len({bare.fingerprint, codebook_fingerprint(code_set.codebooks), code_set.fingerprint}) == 3
    stage = code_set.network.stages[0]
    weight = stage.logits.weight.copy()
    weight.flat[0] += 1 if weight.flat[0] < 0 else -1
    logits = IntegerLayer(weight, stage.logits.bias, stage.logits.shift)
    changed = dataclasses.replace(code_set.network,
                                  stages=(dataclasses.replace(stage, logits=logits), *code_set.network.stages[1:]))
    assert code_set.with_network(changed).fingerprint != code_set.fingerprint  # one weight, another identity
    data = encode_frame(structured_maps(1)[0], code_set, coding="network")
    with pytest.raises(CodebookMismatchError):
        decode_message(data, codebooks=without)  # a receiver without the network is told, not misled
    registry = CodebookRegistry()
    registry.add("without", without)
    registry.add("with", code_set)
    assert np.array_equal(decode_message(data, codebooks=registry).indices, structured_maps(1)[0])


def test_a_network_for_fewer_stages_codes_only_its_prefixes(code_set: CodebookSet) -> None:
    two = code_set.with_network(first_two_stages())
    indices = structured_maps(1, seed=2)[0]
    assert decode_message(encode_frame(indices, two, coding="network", num_stages=2), codebooks=two).num_stages == 2
    with pytest.raises(ValueError, match="prefixes"):
        encode_frame(indices, two, coding="network")
    assert decode_message(encode_frame(indices, two, coding="auto"), codebooks=two).num_stages == N_Q  # tables
    with pytest.raises(ValueError, match="K = 16"):
        CodebookSet(np.zeros((N_Q, 8, 4), np.float32), None, code_set.network)
    with pytest.raises(ValueError, match="coding='network' needs"):
        encode_frame(indices, code_set.with_network(None), coding="network")


def test_forged_network_flags_are_refused(code_set: CodebookSet) -> None:
    data = bytearray(encode_frame(structured_maps(1)[0, :2], code_set, coding="network"))
    for flags, error in ((FLAG_NETWORK, InconsistentMessageError),  # without the entropy flag
                         (FLAG_ENTROPY | FLAG_NETWORK | FLAG_CONTEXT, InconsistentMessageError),
                         (FLAG_ENTROPY | 0x10, UnsupportedVersionError)):
        forged = bytearray(data)
        forged[5] = flags
        with pytest.raises(error):
            decode_message(refix_crc(forged), codebooks=code_set)
    later = bytearray(data)
    later[8] = 1  # stages 1..2 claimed: the network codes prefixes from stage 0 only
    with pytest.raises(InconsistentMessageError, match="stage 0"):
        decode_message(refix_crc(later), codebooks=code_set)
    two = code_set.with_network(first_two_stages())
    deeper = bytearray(encode_frame(structured_maps(1)[0, :2], two, coding="network"))
    struct.pack_into("<B", deeper, 9, 3)  # three stages claimed, the network has two
    with pytest.raises(InconsistentMessageError, match="prefixes"):
        decode_message(refix_crc(deeper), codebooks=two)


@pytest.mark.parametrize("bundle_bytes", [None, 600])
def test_tiles_and_bundles_coded_with_the_network(code_set: CodebookSet, bundle_bytes: int | None) -> None:
    indices = structured_maps(1, seed=4, height=16, width=20)[0]
    packets = encode_tiles(indices, code_set, tile_size=8, coding="network", bundle_bytes=bundle_bytes)
    assembly = assemble_tiles(packets, code_set, 16, 20)
    assert not assembly.rejected and assembly.valid.all() and np.array_equal(assembly.indices, indices)
    fixed = encode_tiles(indices, code_set, tile_size=8, coding="fixed", bundle_bytes=bundle_bytes)
    assert sum(map(len, packets)) < sum(map(len, fixed))
    budget = sum(map(len, packets)) // 2
    partial = encode_tiles(indices, code_set, tile_size=8, coding="network", max_bytes=budget,
                           bundle_bytes=bundle_bytes)
    assert 0 < sum(map(len, partial)) <= budget
    received = assemble_tiles(partial, code_set, 16, 20)
    counts = received.stage_counts
    for stage in range(N_Q):
        sent = counts > stage
        assert np.array_equal(received.indices[stage][sent], indices[stage][sent])
    with pytest.raises(ValueError, match="stage 0"):
        encode_tiles(indices, code_set, tile_size=8, coding="network", stages_per_packet=1)
    groups = encode_tiles(indices, code_set, tile_size=8, coding="auto", stages_per_packet=1)  # tables past stage 0
    assert np.array_equal(assemble_tiles(groups, code_set, 16, 20).indices, indices)


def test_the_wire_and_the_link_send_network_coded_messages(tmp_path) -> None:
    torch.manual_seed(0)
    codec = ReVQomCodec(channels=16, reduction=4, codebook_size=K, num_stages=N_Q).eval()
    wire = CodecWire(codec)
    network = trained_network()[1]
    own = codebook_fingerprint(codec.quantizer.codebooks.numpy())
    save_context_network(tmp_path / "other.safetensors", network, bytes(16))
    with pytest.raises(CodebookMismatchError):  # fitted on other codebooks
        wire.import_context_network(str(tmp_path / "other.safetensors"))
    plain = wire.fingerprint()
    path = tmp_path / "network.safetensors"
    save_context_network(path, network, own)
    assert wire.import_context_network(str(path)).digest == network.digest
    assert wire.fingerprint() != plain and wire.codebook_set().network is wire.context_network
    features = torch.randn(3, 16, H, W)
    sent = transmit(wire, features, Link(coding="network"), frame_id=5)
    expected = codec.decode(sent.indices)
    assert torch.equal(sent.features[1:], expected[1:])  # lossless: the collaborators' codes arrive unchanged
    for row in sent.senders:
        message = encode_frame(sent.indices[row].numpy(), wire.codebook_set(), coding="network", frame_id=5,
                               agent_id=row)
        assert sent.sent_bytes[row] == len(message)
        assert decode_message(message, codebooks=wire.codebook_set()).network_model
    tiled = transmit(wire, features, Link(coding="network", max_bytes=300, tile_size=4), frame_id=5)
    assert all(0 < size <= 300 for size in tiled.sent_bytes.values())
    wire.context_network = None
    assert wire.fingerprint() == plain
    with pytest.raises(ValueError, match="needs codebooks with a context network"):
        transmit(wire, features, Link(coding="network"))
