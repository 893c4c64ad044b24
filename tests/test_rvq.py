"""ResidualVQ: encoding, EMA update, k-means, dead-code revival, gradients, dtypes."""

import math

import pytest
import torch

from revqom_plugin.codec import ResidualVQ, nearest_codeword
from revqom_plugin.codec.kmeans import kmeans


def brute_force_rvq(z: torch.Tensor, codebooks: torch.Tensor) -> torch.Tensor:
    """Reference greedy RVQ with explicit distances: [N, D, H, W] -> [N, n_q, H, W]."""
    n, d, h, w = z.shape
    residual = z.permute(0, 2, 3, 1).reshape(-1, d).double()
    codes = []
    for codebook in codebooks.double():
        dist = ((residual[:, None, :] - codebook[None]) ** 2).sum(-1)
        idx = dist.argmin(1)
        codes.append(idx)
        residual = residual - codebook[idx]
    return torch.stack(codes).view(-1, n, h, w).permute(1, 0, 2, 3)


@pytest.mark.parametrize("codebook_size", [4, 16, 64, 256, 1024])
def test_nearest_codeword_matches_brute_force(codebook_size: int) -> None:
    vectors = torch.randn(5000, 8)
    codebook = torch.randn(codebook_size, 8)
    dist = torch.cdist(vectors.double(), codebook.double())
    expected = dist.argmin(1)
    got = nearest_codeword(vectors, codebook)
    # Any disagreement must be an fp32 near-tie, not a wrong answer.
    differ = got != expected
    gap = dist[differ, got[differ]] - dist[differ, expected[differ]]
    assert int(differ.sum()) <= 2 and bool((gap.abs() < 1e-5).all())


def test_nearest_codeword_ties_go_to_lowest_index() -> None:
    codebook = torch.tensor([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    vectors = torch.zeros(100, 2)
    assert bool((nearest_codeword(vectors, codebook) == 1).all())
    # K >= 32 on CPU takes the thread-pool path: all 256 codes tie, the first must win.
    collapsed = torch.zeros(256, 2)
    assert bool((nearest_codeword(torch.zeros(5000, 2), collapsed) == 0).all())


def test_encode_matches_brute_force_and_decode_sums_codewords() -> None:
    rvq = ResidualVQ(dim=6, codebook_size=16, num_stages=3, kmeans_init=False)
    z = torch.randn(2, 6, 5, 7)
    indices = rvq.encode(z)
    assert indices.shape == (2, 3, 5, 7) and indices.dtype == torch.int64
    assert torch.equal(indices, brute_force_rvq(z, rvq.codebooks))
    manual = sum(rvq.codebooks[s][indices[:, s]] for s in range(3)).permute(0, 3, 1, 2)
    assert torch.allclose(rvq.decode(indices), manual, atol=1e-6)


def test_eval_forward_equals_encode_decode_exactly() -> None:
    rvq = ResidualVQ(dim=4, codebook_size=8, num_stages=2, kmeans_init=False).eval()
    z = torch.randn(3, 4, 6, 6)
    out = rvq(z)
    assert torch.equal(out.indices, rvq.encode(z))
    assert torch.equal(out.quantized, rvq.decode(out.indices))


def test_ema_update_matches_hand_computation() -> None:
    alpha, eps = 0.5, 1e-5
    rvq = ResidualVQ(dim=1, codebook_size=2, num_stages=1, ema_alpha=alpha, eps=eps,
                     kmeans_init=False, dead_code_threshold=0.0)
    with torch.no_grad():
        rvq.codebooks.copy_(torch.tensor([[[0.0], [10.0]]]))
        rvq.ema_sums.copy_(rvq.codebooks)
        rvq.ema_counts.fill_(1.0)
    rvq.train()
    out = rvq(torch.tensor([1.0, 2.0, 9.0]).view(1, 1, 1, 3))
    assert out.indices.flatten().tolist() == [0, 0, 1]
    # Hand computation: hits (2, 1), batch sums (3, 9).
    counts = [(1 - alpha) * 1 + alpha * 2, (1 - alpha) * 1 + alpha * 1]  # 1.5, 1.0
    sums = [(1 - alpha) * 0 + alpha * 3, (1 - alpha) * 10 + alpha * 9]  # 1.5, 9.5
    total = sum(counts)
    smoothed = [(c + eps) / (total + 2 * eps) * total for c in counts]
    expected = [s / c for s, c in zip(sums, smoothed)]
    assert rvq.ema_counts.flatten().tolist() == pytest.approx(counts)
    assert rvq.ema_sums.flatten().tolist() == pytest.approx(sums)
    assert rvq.codebooks.flatten().tolist() == pytest.approx(expected, rel=1e-6)
    assert rvq.decay == pytest.approx(1 - alpha)


def test_no_ema_update_in_eval_mode() -> None:
    rvq = ResidualVQ(dim=3, codebook_size=4, num_stages=2, kmeans_init=False).eval()
    before = rvq.codebooks.clone()
    rvq(torch.randn(2, 3, 4, 4))
    rvq.encode(torch.randn(2, 3, 4, 4))
    assert torch.equal(before, rvq.codebooks)


def test_dead_codes_are_revived_on_poorly_coded_pixels_not_background() -> None:
    rvq = ResidualVQ(dim=2, codebook_size=8, num_stages=1, ema_alpha=0.8,
                     kmeans_init=False, dead_code_threshold=1.0)
    with torch.no_grad():
        rvq.codebooks[0, 0] = 0.0
        rvq.codebooks[0, 1:] = 100.0  # far from all data: never used, dead after one step
        rvq.ema_sums.copy_(rvq.codebooks)
    background = torch.zeros(1000, 2)
    foreground = torch.tensor([[5.0, 5.0], [6.0, 4.0], [4.0, 6.0], [7.0, 7.0],
                               [5.5, 3.0], [3.0, 5.5], [8.0, 6.0], [6.0, 8.0]])
    z = torch.cat([background, foreground]).T.reshape(1, 2, 1, -1)
    rvq.train()
    rvq(z)
    revived = rvq.codebooks[0, 1:]
    for code in revived:
        assert bool((foreground == code).all(dim=1).any()), f"revived code {code} is not a foreground vector"
    assert len({tuple(c.tolist()) for c in revived}) == 7  # distinct, without replacement
    # Next step: foreground pixels use the revived codes.
    out = rvq(z)
    used = set(out.indices.flatten()[1000:].tolist())
    assert used - {0}, "revived codes are not used"


def test_kmeans_init_runs_once_and_fits_data() -> None:
    centers = torch.tensor([[0.0, 0.0], [5.0, 5.0], [-5.0, 5.0], [5.0, -5.0]])
    samples = centers.repeat_interleave(200, 0) + 0.01 * torch.randn(800, 2)
    found, sizes = kmeans(samples, 4, iterations=20)
    assert sizes.sum() == 800
    assert torch.cdist(centers, found).min(1).values.max() < 0.05

    rvq = ResidualVQ(dim=2, codebook_size=4, num_stages=2, kmeans_init=True)
    assert not bool(rvq.initialized)
    rvq.train()
    out = rvq(samples.T.reshape(1, 2, 1, 800))
    assert bool(rvq.initialized)
    assert float(out.commit_loss) < 1e-3
    snapshot = rvq.codebooks.clone()
    rvq.eval()
    rvq(samples.T.reshape(1, 2, 1, 800))
    assert torch.equal(snapshot, rvq.codebooks)


def test_straight_through_gradient_is_identity() -> None:
    rvq = ResidualVQ(dim=4, codebook_size=8, num_stages=3).train()
    z = torch.randn(2, 4, 3, 3, requires_grad=True)
    out = rvq(z)
    weights = torch.randn_like(z)
    (out.quantized * weights).sum().backward()
    assert torch.equal(z.grad, weights)


def test_commit_loss_is_mse_to_the_quantized_value_and_pulls_z() -> None:
    rvq = ResidualVQ(dim=4, codebook_size=8, num_stages=2, kmeans_init=False).eval()
    z = torch.randn(2, 4, 3, 3, requires_grad=True)
    out = rvq(z)
    expected = ((z.detach() - rvq.decode(out.indices)) ** 2).mean()
    assert float(out.commit_loss.detach()) == pytest.approx(float(expected), rel=1e-5)
    out.commit_loss.backward()
    assert torch.allclose(z.grad, 2 * (z.detach() - rvq.decode(out.indices)) / z.numel(), atol=1e-7)


def test_distances_are_fp32_under_autocast() -> None:
    rvq = ResidualVQ(dim=8, codebook_size=16, num_stages=2, kmeans_init=False).eval()
    z = torch.randn(1, 8, 6, 6)
    reference = rvq.encode(z)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert torch.equal(rvq.encode(z), reference)
        out = rvq(z)
    assert torch.equal(out.indices, reference)
    assert rvq.codebooks.dtype == torch.float32


def test_bits_per_pixel() -> None:
    for k in (4, 16, 64, 256, 1024):
        for n_q in (1, 2, 3, 4):
            assert ResidualVQ(4, k, n_q).bits_per_pixel == n_q * math.log2(k)


@pytest.mark.parametrize(
    "kwargs", [dict(dim=0), dict(codebook_size=1), dict(num_stages=0), dict(ema_alpha=0.0),
               dict(ema_alpha=1.5), dict(dead_code_threshold=-1.0)],
)
def test_invalid_constructor_arguments(kwargs: dict) -> None:
    args = dict(dim=4, codebook_size=8, num_stages=2) | kwargs
    with pytest.raises(ValueError):
        ResidualVQ(**args)


def test_bad_inputs_raise_value_error() -> None:
    rvq = ResidualVQ(dim=4, codebook_size=8, num_stages=2).eval()
    with pytest.raises(ValueError, match=r"\[N, 4, H, W\]"):
        rvq.encode(torch.randn(2, 5, 3, 3))
    with pytest.raises(ValueError, match="NaN"):
        rvq.encode(torch.full((1, 4, 2, 2), float("nan")))
    with pytest.raises(ValueError, match="NaN"):
        rvq(torch.tensor([1.0, float("inf"), 0.0, 0.0]).view(1, 4, 1, 1))
    with pytest.raises(ValueError, match="out of range"):
        rvq.decode(torch.full((1, 2, 2, 2), 8))
    with pytest.raises(ValueError, match="shape"):
        rvq.decode(torch.zeros(1, 3, 2, 2, dtype=torch.long))
    with pytest.raises(ValueError, match="integer"):
        rvq.decode(torch.zeros(1, 2, 2, 2))
    with pytest.raises(ValueError, match="do not fit"):
        rvq.load_codebooks_(torch.zeros(2, 8, 5))


def test_no_revival_when_the_batch_is_coded_exactly() -> None:
    rvq = ResidualVQ(dim=2, codebook_size=4, num_stages=1, kmeans_init=False, dead_code_threshold=1.0)
    with torch.no_grad():
        rvq.codebooks[0] = torch.tensor([[0.0, 0.0], [50.0, 50.0], [60.0, 60.0], [70.0, 70.0]])
        rvq.ema_sums.copy_(rvq.codebooks)
    rvq.train()
    rvq(torch.zeros(1, 2, 4, 4))  # every pixel sits exactly on code 0
    assert len({tuple(c.tolist()) for c in rvq.codebooks[0]}) == 4, "dead codes were duplicated onto code 0"
    assert bool((rvq.ema_counts[0, 1:] < 1.0).all())  # still dead, revived once something is miscoded
