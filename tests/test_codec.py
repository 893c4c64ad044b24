"""ReVQomCodec: architecture, losses, gradients, shapes and bpp, wire round trip, codebook files."""

import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from revqom_plugin.bitstream import (
    OVERHEAD_BYTES,
    CodebookFileError,
    CodebookMismatchError,
    InconsistentMessageError,
    MessageError,
    decode_message,
    load_codebooks,
)
from revqom_plugin.codec import CodecOutput, ReVQomCodec, code_usage, dead_codes, perplexity, usage_report
from support.wires import trained_codec, wire_of


def test_architecture_follows_the_protocol_table() -> None:
    codec = ReVQomCodec()
    assert codec.reduced_channels == 16 and codec.quantizer.dim == 16
    conv, norm = codec.encoder
    assert isinstance(conv, torch.nn.Conv2d) and conv.kernel_size == (1, 1)
    assert (conv.in_channels, conv.out_channels) == (256, 16)
    assert isinstance(norm, torch.nn.GroupNorm) and norm.num_channels == 16
    kinds = [type(m).__name__ for m in codec.decoder]
    assert kinds == ["Conv2d", "ReLU", "GroupNorm", "Conv2d", "ReLU"]
    assert (codec.decoder[0].in_channels, codec.decoder[0].out_channels) == (16, 16)
    assert (codec.decoder[3].in_channels, codec.decoder[3].out_channels) == (16, 256)
    assert codec.quantizer.codebooks.shape == (3, 64, 16)
    assert codec.quantizer.ema_alpha == 0.8
    assert codec.bits_per_pixel == 18 and codec.compression_ratio == pytest.approx(8192 / 18)


@pytest.mark.parametrize("codebook_size", [4, 16, 64, 256, 1024])
@pytest.mark.parametrize("num_stages", [1, 2, 3, 4])
def test_shapes_bpp_and_message_size(codebook_size: int, num_stages: int) -> None:
    codec, x = trained_codec(codebook_size=codebook_size, num_stages=num_stages)
    out = codec(x)
    assert isinstance(out, CodecOutput)
    assert out.features.shape == x.shape
    assert out.indices.shape == (2, num_stages, 8, 8) and out.indices.dtype == torch.int64
    assert int(out.indices.min()) >= 0 and int(out.indices.max()) < codebook_size
    bits = num_stages * math.log2(codebook_size)
    assert out.bits_per_pixel == bits
    messages = wire_of(codec).compress(x)
    assert len(messages) == 2
    assert all(len(m) == OVERHEAD_BYTES + math.ceil(8 * 8 * bits / 8) for m in messages)


def test_paper_setting_message_is_36864_payload_bytes() -> None:
    codec = ReVQomCodec(channels=256, reduction=16, codebook_size=64, num_stages=3).eval()
    (message,) = wire_of(codec).compress(torch.randn(1, 256, 128, 128))
    assert len(message) == 128 * 128 * 18 // 8 + OVERHEAD_BYTES == 36864 + OVERHEAD_BYTES


def test_round_trip_equals_in_graph_decoder_output_exactly() -> None:
    codec, x = trained_codec(codebook_size=64, num_stages=3)
    with torch.no_grad():
        in_graph = codec(x)
    messages = wire_of(codec).compress(x)
    restored = wire_of(codec).decompress(messages)
    assert torch.equal(restored, in_graph.features)
    assert torch.equal(codec.encode(x), in_graph.indices)
    assert np.array_equal(decode_message(messages[1]).indices, in_graph.indices[1].numpy())


def test_losses_are_weighted_and_reach_the_encoder() -> None:
    codec = ReVQomCodec(channels=32, reduction=4, commit_weight=0.05, ortho_weight=1e-4, recon_weight=0.0).train()
    x = torch.randn(2, 32, 6, 6, requires_grad=True)
    out = codec(x)
    assert set(out.losses) == {"commit", "ortho"}  # the paper's losses
    assert float(out.losses["ortho"].detach()) == pytest.approx(1e-4 * float(codec.ortho_loss().detach()), rel=1e-6)
    task = out.features.square().mean()
    (task + sum(out.losses.values())).backward()
    encoder_grad = codec.encoder[0].weight.grad
    assert encoder_grad is not None and bool(torch.isfinite(encoder_grad).all()) and float(encoder_grad.abs().sum()) > 0
    assert x.grad is not None and float(x.grad.abs().sum()) > 0


def test_reconstruction_loss_is_the_weighted_relative_error() -> None:
    torch.manual_seed(0)
    codec = ReVQomCodec(channels=32, reduction=4, recon_weight=2.0).train()
    x = torch.rand(2, 32, 6, 6, requires_grad=True)
    out = codec(x)
    assert set(out.losses) == {"commit", "ortho", "recon"}
    expected = ((out.features - x) ** 2).sum() / (x ** 2).sum()
    assert float(out.losses["recon"].detach()) == pytest.approx(2.0 * float(expected.detach()), rel=1e-5)
    assert float(ReVQomCodec.reconstruction_error(torch.zeros_like(x), x)) == pytest.approx(1.0)
    out.losses["recon"].backward()
    assert float(codec.decoder[3].weight.grad.abs().sum()) > 0


def test_reconstruction_loss_trains_the_codec_towards_its_input() -> None:
    torch.manual_seed(0)
    codec = ReVQomCodec(channels=32, reduction=4, codebook_size=16, num_stages=2, recon_weight=1.0,
                        lstsq_init=False).train()
    x = torch.rand(8, 32, 6, 6)
    optimizer = torch.optim.Adam(codec.parameters(), lr=1e-2)
    first = None
    for _ in range(60):
        loss = codec(x).losses["recon"]
        first = float(loss.detach()) if first is None else first
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert float(codec(x).losses["recon"].detach()) < 0.5 * first


def test_lstsq_init_fits_the_decoder_to_the_first_batch_at_its_scale() -> None:
    torch.manual_seed(0)
    features = torch.relu(20.0 + 40.0 * torch.randn(4, 64, 8, 8))  # raw BEV features: mean ~20
    fitted = ReVQomCodec(channels=64, reduction=4, codebook_size=16, num_stages=2).train()
    plain = ReVQomCodec(channels=64, reduction=4, codebook_size=16, num_stages=2, lstsq_init=False).train()
    with torch.no_grad():
        error_fitted = float(fitted.reconstruction_error(fitted(features).features, features))
        error_plain = float(plain.reconstruction_error(plain(features).features, features))
        # the fit happens once: a second batch leaves the output conv alone
        weight = fitted.decoder[3].weight.clone()
        fitted(features * 2)
    assert error_plain > 0.9  # a fresh decoder's output is ~100x too small
    assert error_fitted < 0.6 * error_plain
    assert torch.equal(fitted.decoder[3].weight, weight)


def test_lstsq_fit_stays_bounded_on_collinear_hidden_channels() -> None:
    torch.manual_seed(0)
    codec = ReVQomCodec(channels=64, reduction=4, codebook_size=16, num_stages=2, lstsq_init=False)
    with torch.no_grad():
        codec.decoder[0].weight[1] = codec.decoder[0].weight[0]  # two identical hidden channels
        codec.decoder[0].bias[1] = codec.decoder[0].bias[0]
        features = torch.relu(20.0 + 40.0 * torch.randn(4, 64, 8, 8))
        z_q = codec.quantizer.decode(codec.quantizer.encode(codec.encoder(features)))
        error = codec.fit_output_layer(z_q, features)
    weight = codec.decoder[3].weight
    assert bool(torch.isfinite(weight).all()) and bool(torch.isfinite(codec.decoder[3].bias).all())
    assert error < 1.0
    # ridge: the duplicated channels share their weight instead of cancelling each other
    assert torch.allclose(weight[:, 0], weight[:, 1], atol=1e-3)


def test_lstsq_init_needs_kmeans_init() -> None:
    with pytest.raises(ValueError, match="kmeans_init"):
        ReVQomCodec(channels=32, reduction=4, lstsq_init=True, kmeans_init=False)
    assert not ReVQomCodec(channels=32, reduction=4, kmeans_init=False).lstsq_init


def test_negative_reconstruction_weight_is_refused() -> None:
    with pytest.raises(ValueError, match="recon_weight"):
        ReVQomCodec(channels=32, reduction=4, recon_weight=-1.0)


def test_task_gradient_alone_reaches_the_encoder_through_straight_through() -> None:
    codec = ReVQomCodec(channels=32, reduction=4, commit_weight=0.0, ortho_weight=0.0).train()
    out = codec(torch.randn(2, 32, 6, 6))
    out.features.sum().backward()
    assert float(codec.encoder[0].weight.grad.abs().sum()) > 0
    assert float(codec.decoder[0].weight.grad.abs().sum()) > 0


def test_ortho_loss_is_zero_for_orthonormal_rows() -> None:
    codec = ReVQomCodec(channels=64, reduction=4)
    q, _ = torch.linalg.qr(torch.randn(64, 16))
    with torch.no_grad():
        codec.encoder[0].weight.copy_(q.T.reshape(16, 64, 1, 1))
    assert float(codec.ortho_loss().detach()) < 1e-10
    with torch.no_grad():
        codec.encoder[0].weight.mul_(2.0)
    assert float(codec.ortho_loss().detach()) == pytest.approx(16 * 9, rel=1e-4)


def test_mismatched_codebooks_are_refused() -> None:
    sender, x = trained_codec()
    receiver, _ = trained_codec()
    messages = wire_of(sender).compress(x)
    with pytest.raises(CodebookMismatchError) as info:
        wire_of(receiver).decompress(messages)
    assert info.value.received == wire_of(sender).fingerprint().hex()
    assert info.value.expected == wire_of(receiver).fingerprint().hex()
    assert isinstance(info.value, MessageError)


def test_messages_with_other_settings_or_sizes_are_refused() -> None:
    codec, x = trained_codec(codebook_size=64)
    other, _ = trained_codec(codebook_size=16)
    with pytest.raises(InconsistentMessageError, match="K, n_q, dim"):
        wire_of(codec).decompress(wire_of(other).compress(x))
    small = wire_of(codec).compress(torch.randn(1, 32, 4, 4))
    with pytest.raises(InconsistentMessageError, match="different H x W"):
        wire_of(codec).decompress(wire_of(codec).compress(x)[:1] + small)
    with pytest.raises(MessageError, match="no messages"):
        wire_of(codec).decompress([])
    with pytest.raises(MessageError):
        wire_of(codec).decompress([b"garbage"])


def test_wrong_feature_shape_is_a_clear_error() -> None:
    codec = ReVQomCodec(channels=32, reduction=4)
    with pytest.raises(ValueError, match=r"\[N, 32, H, W\]"):
        codec(torch.randn(2, 16, 4, 4))
    with pytest.raises(ValueError, match=r"\[N, 32, H, W\]"):
        wire_of(codec).compress(torch.randn(32, 4, 4))


@pytest.mark.parametrize(
    "kwargs, match",
    [(dict(channels=30, reduction=4), "divide"), (dict(codebook_size=48), "power of two"),
     (dict(groups=3), "groups"), (dict(commit_weight=-1.0), ">= 0"),
     (dict(decoder_kernel_size=2), "odd"), (dict(decoder_kernel_size=0), "odd"),
     (dict(normalization="layer"), "normalization")],
)
def test_invalid_codec_settings(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ReVQomCodec(**kwargs)


@torch.no_grad()
def test_wider_decoder_kernel_reads_the_neighbours_codes_and_not_the_missing_ones() -> None:
    torch.manual_seed(0)
    features = torch.relu(torch.randn(1, 32, 6, 6))
    for kernel, neighbours_matter in ((1, False), (3, True)):
        codec = ReVQomCodec(channels=32, reduction=4, codebook_size=16, num_stages=2, decoder_kernel_size=kernel)
        assert codec.decoder[0].kernel_size == (kernel, kernel)
        codec.train()(features)  # k-means and the output-layer fit
        codec.eval()
        indices = codec.encode(features)
        changed = indices.clone()
        changed[0, :, 2, 3] = (changed[0, :, 2, 3] + 1) % 16  # one pixel's codes
        # before the decoder's GroupNorm, which mixes the whole map
        hidden = [codec.decoder[:2](codec.quantizer.decode(codes)) for codes in (changed, indices)]
        difference = (hidden[0] - hidden[1]).abs().sum(dim=1)[0]
        assert float(difference[2, 3]) > 0
        assert (float(difference[2, 2]) > 0) == neighbours_matter  # its left neighbour
        assert float(difference[2, 5]) == 0  # two pixels away: outside a 3x3 kernel too
        # a pixel that did not arrive: what stands at it does not reach the received ones
        counts = torch.full((1, 6, 6), 2)
        counts[0, 2, 3] = 0
        missing = torch.stack([codec.decode_partial(codes, counts) for codes in (indices, changed)])
        assert torch.equal(missing[0][..., 2, 2], missing[1][..., 2, 2])


@torch.no_grad()
def test_batch_normalization_codes_each_pixel_on_a_fixed_scale() -> None:
    torch.manual_seed(0)
    features = torch.relu(torch.randn(4, 32, 6, 6))
    decoded = {}
    for normalization in ("group", "batch"):
        codec = ReVQomCodec(channels=32, reduction=4, codebook_size=16, num_stages=2, normalization=normalization)
        norms = [type(codec.encoder[1]).__name__, type(codec.decoder[2]).__name__]
        assert norms == ["GroupNorm"] * 2 if normalization == "group" else ["BatchNorm2d"] * 2
        codec.train()(features)
        codec.eval()
        # the same pixels inside a map twice as bright elsewhere: coded alike only with batch norm
        brighter = features[:1].clone()
        brighter[..., 3:, :] *= 2
        indices = codec.encode(torch.cat([features[:1], brighter]))
        same = torch.equal(indices[0, :, :3], indices[1, :, :3])
        assert same == (normalization == "batch")
        decoded[normalization] = codec.decode(indices)
        counts = torch.full((2, 6, 6), 2)
        counts[:, 0, 0] = 0
        partial = codec.decode_partial(indices, counts)
        exact = torch.equal(partial[..., 1:, :], decoded[normalization][..., 1:, :])
        assert exact == (normalization == "batch")  # no map statistics: received pixels decode exactly
    assert bool(torch.isfinite(decoded["batch"]).all())


def test_codebook_export_import_round_trip(tmp_path) -> None:
    sender, x = trained_codec()
    path = tmp_path / "codebooks.safetensors"
    fingerprint = wire_of(sender).export_codebooks(str(path), {"model": "test"})
    assert fingerprint == wire_of(sender).fingerprint()
    loaded = load_codebooks(path)
    assert loaded.metadata["model"] == "test" and loaded.fingerprint == fingerprint
    receiver = ReVQomCodec(channels=32, reduction=4)
    receiver.load_state_dict(sender.state_dict())
    with torch.no_grad():
        receiver.quantizer.codebooks.add_(1.0)  # out of sync
    with pytest.raises(CodebookMismatchError):
        wire_of(receiver).decompress(wire_of(sender).compress(x))
    assert wire_of(receiver).import_codebooks(str(path)) == fingerprint
    assert torch.equal(wire_of(receiver).decompress(wire_of(sender).compress(x)), wire_of(sender).decompress(wire_of(sender).compress(x)))


def test_codebook_file_errors(tmp_path) -> None:
    from safetensors.numpy import save_file

    codec, _ = trained_codec()
    bad = tmp_path / "tampered.safetensors"
    codebooks = codec.quantizer.codebooks.numpy().copy()
    save_file({"codebooks": codebooks + 1}, str(bad), metadata={
        "format": "revqom-codebooks", "format_version": "1", "fingerprint": wire_of(codec).fingerprint().hex()})
    with pytest.raises(CodebookMismatchError):
        load_codebooks(bad)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(CodebookFileError):
        load_codebooks(junk)
    with pytest.raises(CodebookFileError):
        load_codebooks(tmp_path / "missing.safetensors")
    other = tmp_path / "other.safetensors"
    save_file({"weights": codebooks}, str(other))
    with pytest.raises(CodebookFileError):
        load_codebooks(other)
    wrong_shape = ReVQomCodec(channels=32, reduction=4, codebook_size=16)
    good = tmp_path / "good.safetensors"
    wire_of(codec).export_codebooks(str(good))
    with pytest.raises(ValueError, match="do not fit"):
        wire_of(wrong_shape).import_codebooks(str(good))


def test_diagnostics() -> None:
    indices = torch.tensor([[[[0, 0], [0, 1]], [[2, 2], [2, 2]]]])  # [1, 2, 2, 2]
    usage = code_usage(indices, 4)
    assert usage.tolist() == [[3, 1, 0, 0], [0, 0, 4, 0]]
    ppl = perplexity(usage)
    p = torch.tensor([0.75, 0.25])
    assert float(ppl[0]) == pytest.approx(float(torch.exp(-(p * p.log()).sum())))
    assert float(ppl[1]) == pytest.approx(1.0)
    codec, x = trained_codec(codebook_size=16)
    report = usage_report(codec.quantizer, codec.encode(x))
    assert len(report) == 3 and all(1 <= row["perplexity"] <= 16 for row in report)
    assert dead_codes(codec.quantizer).tolist() == [row["dead_codes"] for row in report]


def test_codec_package_does_not_import_opencood() -> None:
    code = "import sys, revqom_plugin.codec, revqom_plugin.bitstream; print('opencood' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
