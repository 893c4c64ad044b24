"""Adaptive bitrate: quantizer dropout, stage prefixes, byte budgets."""

import numpy as np
import pytest
import torch

from revqom_plugin.bitstream import (
    OVERHEAD_BYTES_V2,
    BudgetExceededError,
    CodebookSet,
    decode_message,
    encode_frame,
    fit_tables,
)
from revqom_plugin.deploy.synthetic_codes import blob_map
from revqom_plugin.codec import ResidualVQ, ReVQomCodec
from support.wires import trained_codec, wire_of


def test_dropout_is_off_by_default_and_changes_nothing() -> None:
    x = torch.randn(2, 8, 5, 5)
    torch.manual_seed(3)
    plain = ResidualVQ(8, 16, 3).train()
    out_plain = plain(x)
    rng_after_plain = torch.rand(())
    torch.manual_seed(3)
    explicit = ResidualVQ(8, 16, 3, quantizer_dropout=0.0).train()
    out_explicit = explicit(x)
    assert torch.equal(out_plain.quantized, out_explicit.quantized)
    assert torch.equal(plain.codebooks, explicit.codebooks)
    assert out_plain.active_stages == 3
    assert torch.equal(torch.rand(()), rng_after_plain)  # no random numbers drawn


def test_dropout_draws_prefixes_and_updates_only_their_stages() -> None:
    rvq = ResidualVQ(8, 16, 4, quantizer_dropout=1.0, dead_code_threshold=0.0).train()
    x = torch.randn(2, 8, 6, 6)
    rvq(x)  # k-means init + first update
    seen = set()
    for _ in range(40):
        before = rvq.codebooks.clone(), rvq.ema_counts.clone()
        out = rvq(torch.randn(2, 8, 6, 6))
        active = out.active_stages
        seen.add(active)
        assert rvq.last_active_stages == active
        assert out.indices.shape == (2, 4, 6, 6)  # all stages still reported
        # the output is the prefix sum with the codebooks used for the search (before the EMA step)
        expected = sum(before[0][s][out.indices[:, s]] for s in range(active)).permute(0, 3, 1, 2)
        assert torch.allclose(out.quantized.detach(), expected, atol=1e-6)
        assert torch.equal(rvq.codebooks[active:], before[0][active:])
        assert torch.equal(rvq.ema_counts[active:], before[1][active:])
        if active:
            assert not torch.equal(rvq.ema_counts[:active], before[1][:active])
    assert seen == {1, 2, 3, 4}
    rvq.eval()
    assert rvq(x).active_stages == 4  # never in eval
    with pytest.raises(ValueError):
        ResidualVQ(8, 16, 4, quantizer_dropout=1.5)
    with pytest.raises(ValueError):
        ResidualVQ(8, 16, 4, dropout_min_stages=5)


def test_prefix_encode_and_decode() -> None:
    rvq = ResidualVQ(8, 16, 3).train()
    x = torch.randn(2, 8, 4, 4)
    rvq(x)
    rvq.eval()
    full = rvq.encode(x)
    for stages in (1, 2, 3):
        prefix = rvq.encode(x, num_stages=stages)
        assert torch.equal(prefix, full[:, :stages])
        manual = sum(rvq.codebooks[s][full[:, s]].permute(0, 3, 1, 2) for s in range(stages))
        assert torch.allclose(rvq.decode(prefix), manual, atol=1e-6)
    errors = [float((rvq.decode(full[:, :s]) - x).square().mean()) for s in (1, 2, 3)]
    assert errors[0] >= errors[1] >= errors[2]
    counts = torch.tensor([[[0, 1, 2, 3]] * 4, [[3] * 4] * 4])
    partial = rvq.decode_partial(full, counts)
    assert torch.equal(partial[1], rvq.decode(full)[1])  # bit-exact where all stages arrived
    assert torch.equal(partial[0, :, :, 0], torch.zeros(8, 4))
    assert torch.equal(partial[0, :, :, 2], rvq.decode(full[:, :2])[0, :, :, 2])
    padded = full.clone()
    padded[0, 2] = -1
    assert torch.equal(rvq.decode_partial(padded, torch.full((2, 4, 4), 2))[0], rvq.decode(full[:, :2])[0])
    with pytest.raises(ValueError, match="num_stages"):
        rvq.encode(x, num_stages=0)
    with pytest.raises(ValueError, match="shape"):
        rvq.decode(torch.zeros(1, 4, 2, 2, dtype=torch.long))


def test_codec_trained_with_quantizer_dropout_decodes_every_prefix() -> None:
    torch.manual_seed(0)
    codec = ReVQomCodec(channels=32, reduction=2, codebook_size=16, num_stages=3, quantizer_dropout=0.9,
                        lstsq_init=False)  # learn from the plain init: the losses must fall
    optimizer = torch.optim.Adam(codec.parameters(), lr=3e-3)
    generator = torch.Generator().manual_seed(1)
    basis = torch.randn(6, 32, generator=generator)

    def batch() -> torch.Tensor:
        return torch.relu(torch.einsum("nkhw,kc->nchw", torch.randn(4, 6, 6, 6, generator=generator), basis))

    codec.train()
    losses, active = [], set()
    for _ in range(25):
        x = batch()
        out = codec(x)
        active.add(codec.quantizer.last_active_stages)
        assert out.bits_per_pixel == 4 * codec.quantizer.last_active_stages
        loss = (out.features - x).square().mean() + sum(out.losses.values())
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert len(active) >= 2 and np.isfinite(losses).all()
    assert np.mean(losses[-5:]) < np.mean(losses[:5])
    codec.eval()
    x = batch()
    indices = codec.encode(x)
    errors = []
    for stages in (1, 2, 3):
        restored = codec.decode(indices[:, :stages])
        assert restored.shape == x.shape and bool(torch.isfinite(restored).all())
        errors.append(float((restored - x).square().mean()))
    assert errors[2] <= errors[0] and errors[0] < float(x.square().mean())
    # a sender of 1..n_q stages: the message decodes to the same prefix reconstruction
    for stages in (1, 2, 3):
        messages = wire_of(codec).compress(x, num_stages=stages)
        assert torch.equal(wire_of(codec).decompress(messages), codec.decode(indices[:, :stages]))


@pytest.fixture(scope="module")
def blob_set() -> tuple[CodebookSet, np.ndarray]:
    rng = np.random.default_rng(4)
    tables = fit_tables([blob_map(rng) for _ in range(8)], 64, 3, context=True)
    codebooks = rng.standard_normal((3, 64, 16)).astype(np.float32)
    return CodebookSet(codebooks, tables), blob_map(rng)


@pytest.mark.parametrize("coding", ["fixed", "entropy", "context", "auto"])
def test_budget_picks_the_largest_prefix_that_fits(blob_set, coding: str) -> None:
    code_set, target = blob_set
    sizes = [len(encode_frame(target, code_set, coding=coding, num_stages=s)) for s in (1, 2, 3)]
    assert sizes[0] < sizes[1] < sizes[2]
    budgets = [sizes[0], sizes[0] + 1, sizes[1] - 1, sizes[1], sizes[2] - 1, sizes[2], sizes[2] * 10]
    expected = [1, 1, 1, 2, 2, 3, 3]
    for budget, stages in zip(budgets, expected):
        data = encode_frame(target, code_set, coding=coding, max_bytes=budget)
        assert len(data) <= budget
        message = decode_message(data, codebooks=code_set)
        assert message.num_stages == stages and message.stage_start == 0
        assert np.array_equal(message.indices, target[:stages])
    with pytest.raises(BudgetExceededError):
        encode_frame(target, code_set, coding=coding, max_bytes=sizes[0] - 1)
    with pytest.raises(BudgetExceededError):
        encode_frame(target, code_set, coding=coding, max_bytes=OVERHEAD_BYTES_V2)


def test_codec_budget_per_message() -> None:
    codec, x = trained_codec(channels=16, reduction=2, codebook_size=16, num_stages=3)
    full = wire_of(codec).compress(x, coding="fixed")
    one_stage = wire_of(codec).compress(x, coding="fixed", num_stages=1)
    budget = len(one_stage[0]) + 10
    messages = wire_of(codec).compress(x, coding="fixed", max_bytes=budget)
    assert [len(m) for m in messages] == [len(m) for m in one_stage] and len(full[0]) > budget
    assert torch.equal(wire_of(codec).decompress(messages), codec.decode(codec.encode(x, num_stages=1)))
    mixed = [full[0], one_stage[1]]  # agents with different prefixes decode together
    restored = wire_of(codec).decompress(mixed)
    assert torch.equal(restored[0], codec.decode(codec.encode(x))[0])
    assert torch.equal(restored[1], codec.decode(codec.encode(x, num_stages=1))[1])
