"""The learned context model: integer-exact network, lossless ANS coding, its file format."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from safetensors.numpy import load as load_safetensors
from safetensors.numpy import save as save_safetensors

from support.context_networks import H, K, N_Q, W, structured_maps, trained_network

from revqom_plugin.bitstream import (
    CodebookFileError,
    CodebookMismatchError,
    ContextNetwork,
    CorruptMessageError,
    IntegerLayer,
    context_network_bytes,
    decode_indices_network,
    encode_indices_network,
    fit_tables,
    load_context_network,
    load_context_network_bytes,
    save_context_network,
)
from revqom_plugin.bitstream.context_network import MAX_WEIGHT
from revqom_plugin.bitstream.entropy import encode_indices
from revqom_plugin.codec.context_network import train_context_network, to_integer_network

FINGERPRINT = bytes(range(16))


@pytest.fixture(scope="module")
def trained() -> tuple[torch.nn.Module, ContextNetwork]:
    return trained_network()


def test_lossless_for_maps_prefixes_and_odd_shapes(trained) -> None:
    _, network = trained
    maps = structured_maps(4, seed=9)
    for indices in maps:
        payload = encode_indices_network(indices, network)
        decoded = decode_indices_network(payload, network, N_Q, H, W)
        assert decoded.dtype == np.uint8 and np.array_equal(decoded, indices)
    prefix = maps[0, :1]
    assert np.array_equal(decode_indices_network(encode_indices_network(prefix, network), network, 1, H, W), prefix)
    tile = maps[1, :, 3:8, 2:9]  # a tile: zero padding at its own edges, any size
    assert np.array_equal(decode_indices_network(encode_indices_network(tile, network), network, N_Q, 5, 7), tile)
    single = maps[2, :, :1, :1]
    assert np.array_equal(decode_indices_network(encode_indices_network(single, network), network, N_Q, 1, 1), single)


def test_learns_the_structure_and_rounding_costs_little(trained) -> None:
    model, network = trained
    maps = structured_maps(8, seed=5)
    pixels = maps.shape[0] * H * W
    stage0 = sum(8 * len(encode_indices_network(m[:1], network)) for m in maps) / pixels
    assert stage0 < 2.0  # stage 0 repeats down the columns: far below its 4 bits a pixel
    with torch.no_grad():
        float_bits = [model.bits(torch.as_tensor(maps), s).item() / pixels for s in range(N_Q)]
    assert float_bits[1] < 0.5  # stage 1 follows from stage 0
    assert float_bits[2] > 3.5  # stage 2 is noise: about log2(16) = 4 bits
    total = sum(8 * len(encode_indices_network(m, network)) for m in maps) / pixels
    assert total < 0.7 * np.log2(K) * N_Q
    # the integer network codes like the float one: ANS adds at most about one 32-bit word a map (0.27 bpp here)
    assert sum(float_bits) - 0.05 < total < sum(float_bits) + 0.4
    ideal = sum(network.code_length_bits(m) for m in maps) / pixels  # [n_q] bits a pixel
    assert ideal == pytest.approx(float_bits, abs=0.01) and ideal.sum() <= total
    order0 = fit_tables(structured_maps(32), K, N_Q)
    assert total < sum(8 * len(encode_indices(m, order0)) for m in maps) / pixels


def test_row_by_row_frequencies_equal_the_whole_map_and_are_exact(trained) -> None:
    _, network = trained
    indices = structured_maps(1, seed=3)[0]
    for stage in range(N_Q):
        earlier = network.earlier_features(indices, stage)
        whole = network.frequencies(indices[stage], earlier, stage)
        rows = np.concatenate([network.frequencies(indices[stage], earlier, stage, slice(r, r + 1)) for r in range(H)])
        assert np.array_equal(whole, rows)  # what a receiver computes is what the sender computed
        assert whole.dtype == np.int64 and whole.min() >= 1 and np.all(whole.sum(axis=-1) == 1 << 24)
    layer = network.stages[2].earlier
    rng = np.random.default_rng(0)
    patches = rng.integers(-(1 << 20), 1 << 20, (64, layer.weight[0].size))
    exact = (patches @ layer.weight.reshape(len(layer.weight), -1).T + layer.bias) // (1 << layer.shift)  # int64
    assert np.array_equal(layer.apply(patches.astype(np.float64)), np.clip(exact, -(1 << 20), 1 << 20))


def test_the_same_data_and_seed_give_the_same_network() -> None:
    first = to_integer_network(train_context_network(structured_maps(8), K, steps=5, embed_dim=4, hidden_dim=8,
                                                     progress=False))
    again = to_integer_network(train_context_network(structured_maps(8), K, steps=5, embed_dim=4, hidden_dim=8,
                                                     progress=False))
    other = to_integer_network(train_context_network(structured_maps(8), K, steps=5, embed_dim=4, hidden_dim=8,
                                                     seed=1, progress=False))
    assert first.digest == again.digest != other.digest


def _every_third_row_repeats(count: int, seed: int = 0) -> np.ndarray:
    """[count, 1, H, W] stage-0 codes < K whose row r equals row r - 3: the two rows above
    tell nothing of a row, the third above tells all."""
    rng = np.random.default_rng(seed)
    return np.stack([np.tile(rng.integers(0, K, (3, W)), (H // 3 + 1, 1))[None, :H] for _ in range(count)])


def test_the_window_of_rows_above_is_the_network_s_own() -> None:
    """A network reads the rows its window covers (R x C, the shape of its ``above`` layer):
    codes that repeat every third row cost about 4 bits a pixel with the two rows of the
    releases 22-23 window and about a quarter of that with four; either codes losslessly and
    its receiver's row-by-row frequencies are the sender's."""
    maps = _every_third_row_repeats(32)
    networks = {window: to_integer_network(train_context_network(maps, K, steps=150, batch_size=8, embed_dim=4,
                                                                 hidden_dim=16, above_window=window, progress=False))
                for window in ((2, 5), (4, 3))}
    test_maps = _every_third_row_repeats(8, seed=1)
    bits = {}
    for window, network in networks.items():
        assert network.above_window == window
        bits[window] = sum(network.code_length_bits(m).sum() for m in test_maps) / test_maps[:, 0].size
        for indices in test_maps[:2]:
            payload = encode_indices_network(indices, network)
            assert np.array_equal(decode_indices_network(payload, network, 1, H, W), indices)
            whole = network.frequencies(indices[0], None, 0)
            rows = np.concatenate([network.frequencies(indices[0], None, 0, slice(r, r + 1)) for r in range(H)])
            assert np.array_equal(whole, rows)
    assert bits[(2, 5)] > 3.5 and bits[(4, 3)] < 1.5  # the first three rows: 4 bits each, 12 rows in all
    assert networks[(2, 5)].digest != networks[(4, 3)].digest


def test_bad_payloads_raise_typed_errors(trained) -> None:
    _, network = trained
    indices = structured_maps(1, seed=2)[0]
    payload = encode_indices_network(indices, network)
    with pytest.raises(CorruptMessageError, match="whole 32-bit words"):
        decode_indices_network(payload[:-1], network, N_Q, H, W)
    with pytest.raises(CorruptMessageError, match="left after"):
        decode_indices_network(payload + payload, network, N_Q, H, W)
    with pytest.raises(CorruptMessageError):
        decode_indices_network(payload[:4], network, N_Q, H, W)
    rng = np.random.default_rng(1)
    for _ in range(20):  # garbage decodes to garbage or raises the typed error, never anything else
        garbage = rng.integers(0, 256, len(payload), dtype=np.uint8).tobytes()
        try:
            out = decode_indices_network(garbage, network, N_Q, H, W)
        except CorruptMessageError:
            continue
        assert out.shape == (N_Q, H, W) and out.max() < K
    with pytest.raises(ValueError, match="stages"):
        decode_indices_network(payload, network, N_Q + 1, H, W)
    with pytest.raises(ValueError, match="out of range"):
        encode_indices_network(indices + K, network)
    with pytest.raises(ValueError, match="exceed"):
        encode_indices_network(np.zeros((N_Q + 1, 2, 2), dtype=np.int64), network)


def test_network_validation(trained) -> None:
    _, network = trained
    stage = network.stages[1]
    with pytest.raises(ValueError, match="magnitudes"):
        IntegerLayer(stage.hidden.weight * (MAX_WEIGHT + 1), stage.hidden.bias, 3)
    with pytest.raises(ValueError, match="shift"):
        IntegerLayer(stage.hidden.weight, stage.hidden.bias, 31)
    with pytest.raises(ValueError, match="integers"):
        IntegerLayer(stage.hidden.weight.astype(np.float64), stage.hidden.bias, 3)
    wrong = dataclasses.replace(stage, mix=stage.hidden)
    with pytest.raises(ValueError, match="mix weight"):
        ContextNetwork((network.stages[0], wrong), network.exp_table, network.activation_bits)
    with pytest.raises(ValueError, match="layers"):
        ContextNetwork((stage,), network.exp_table, network.activation_bits)  # stage 0 has no earlier stages
    with pytest.raises(ValueError, match="exp_table"):
        ContextNetwork(network.stages, network.exp_table[::-1], network.activation_bits)
    with pytest.raises(ValueError, match="activation_bits"):
        ContextNetwork(network.stages, network.exp_table, 40)
    for window in ((9, 5), (2, 4), (2, 17)):  # too many rows, even or too many columns
        wide = dataclasses.replace(network.stages[0], above=IntegerLayer(
            np.zeros((*stage.above.weight.shape[:2], *window), dtype=np.int64), stage.above.bias, 0))
        with pytest.raises(ValueError, match="window of rows above"):
            ContextNetwork((wide, *network.stages[1:]), network.exp_table, network.activation_bits)
    other_window = dataclasses.replace(stage, above=IntegerLayer(
        np.zeros((*stage.above.weight.shape[:2], 3, 3), dtype=np.int64), stage.above.bias, 0))
    with pytest.raises(ValueError, match="above weight"):  # every stage reads the same window
        ContextNetwork((network.stages[0], other_window), network.exp_table, network.activation_bits)
    for window in ((2, 4), (9, 5)):  # the float model refuses what the integer network cannot read, before training
        with pytest.raises(ValueError, match="above_window"):
            train_context_network(structured_maps(2), K, steps=1, above_window=window, progress=False)
    big = train_context_network(structured_maps(2), K, steps=1, embed_dim=4, hidden_dim=8, progress=False)
    with torch.no_grad():
        big.stages[0].embedding.weight.mul_(1000)
    with pytest.raises(ValueError, match="embedding"):
        to_integer_network(big)


def test_file_round_trip_and_refusals(tmp_path, trained) -> None:
    _, network = trained
    path = tmp_path / "net.safetensors"
    save_context_network(path, network, FINGERPRINT, {"training": json.dumps({"steps": 150})})
    loaded, metadata = load_context_network(path, FINGERPRINT)
    assert loaded.digest == network.digest and json.loads(metadata["training"]) == {"steps": 150}
    indices = structured_maps(1, seed=4)[0]
    assert encode_indices_network(indices, loaded) == encode_indices_network(indices, network)
    assert load_context_network(path)[0].digest == network.digest  # without a fingerprint to check

    with pytest.raises(CodebookMismatchError):
        load_context_network(path, bytes(16))
    data = path.read_bytes()
    tensors = load_safetensors(data)
    metadata = json.loads(data[8 : 8 + int.from_bytes(data[:8], "little")])["__metadata__"]

    def forged(tensor_changes: dict | None = None, meta_changes: dict | None = None, drop: str | None = None) -> bytes:
        new_tensors = {k: v for k, v in {**tensors, **(tensor_changes or {})}.items() if k != drop}
        return save_safetensors(new_tensors, metadata={**metadata, **(meta_changes or {})})

    weight = tensors["stage1.hidden.weight"].copy()
    weight[0, 0, 0, 0] += 1
    cases = [
        (forged({"stage1.hidden.weight": weight}), "digest"),
        (forged(drop="stage2.logits.bias"), "missing tensor"),
        (forged({"extra": np.zeros(2, dtype=np.int64)}), "extra"),
        (forged({"stage1.hidden.bias": tensors["stage1.hidden.bias"].astype(np.int32)}), "wrong type"),
        (forged(meta_changes={"format": "revqom-codebooks"}), "not a revqom-context-network"),
        (forged(meta_changes={"canary": "0" * 32}), "canary"),
        (forged(meta_changes={"hidden_dim": "17"}), "hidden_dim"),
        (forged(meta_changes={"shifts": "[1]"}), "shifts"),
        (forged(meta_changes={"shifts": "{"}), "JSON"),
        (forged(meta_changes={"num_stages": "-1"}), "num_stages"),
        (forged(meta_changes={"codebook_fingerprint": "xyz"}), "codebook_fingerprint"),
        (data[:100], "cannot read"),
    ]
    for bad, match in cases:
        with pytest.raises(CodebookFileError, match=match):
            load_context_network_bytes(bad)
    with pytest.raises(CodebookFileError, match="cannot read"):
        load_context_network(tmp_path / "missing.safetensors")
    with pytest.raises(CodebookFileError, match="limit"):
        load_context_network(path, max_bytes=100)
    with pytest.raises(ValueError, match="16 bytes"):
        context_network_bytes(network, b"short")


_NETWORK = to_integer_network(train_context_network(structured_maps(8), K, steps=20, embed_dim=4, hidden_dim=8,
                                                    progress=False))
_PAYLOAD = encode_indices_network(structured_maps(1, seed=7)[0], _NETWORK)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(0, len(_PAYLOAD) - 1), st.integers(0, 255)), min_size=1, max_size=4),
       st.integers(0, 8))
def test_mutated_payloads_decode_or_raise_the_typed_error(changes: list[tuple[int, int]], cut: int) -> None:
    data = bytearray(_PAYLOAD)
    for position, value in changes:
        data[position] = value
    data = bytes(data[: len(data) - cut])
    try:
        out = decode_indices_network(data, _NETWORK, N_Q, H, W)
    except CorruptMessageError:
        return
    assert out.shape == (N_Q, H, W) and int(out.max()) < K
