"""Two CPU ranks (gloo) train the codec under DDP; codebooks must stay bit-identical."""

import os
import socket

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from revqom_plugin.codec import ReVQomCodec


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _train_rank(rank: int, world_size: int, port: int, sync: bool, out_dir: str) -> None:
    os.environ["MASTER_ADDR"] = "127.0.0.1"
    os.environ["MASTER_PORT"] = str(port)
    dist.init_process_group("gloo", rank=rank, world_size=world_size)
    try:
        torch.manual_seed(0)  # same initial weights on every rank
        codec = ReVQomCodec(channels=32, reduction=4, codebook_size=16, num_stages=3,
                            dead_code_threshold=2.0, sync_distributed=sync)
        model = torch.nn.parallel.DistributedDataParallel(codec, broadcast_buffers=False)
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
        generator = torch.Generator().manual_seed(100 + rank)  # different data per rank
        for _ in range(4):
            x = torch.randn(2, 32, 8, 8, generator=generator)
            out = model(x)
            loss = (out.features - x).square().mean() + sum(out.losses.values())
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        torch.save({"codebooks": codec.quantizer.codebooks, "counts": codec.quantizer.ema_counts,
                    "weight": codec.encoder[0].weight.detach(),
                    "output_weight": codec.decoder[3].weight.detach()},  # least-squares fitted on batch 1
                   os.path.join(out_dir, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


def _run(tmp_path, sync: bool) -> list[dict]:
    mp.spawn(_train_rank, args=(2, _free_port(), sync, str(tmp_path)), nprocs=2, join=True)
    return [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in range(2)]


def test_codebooks_bit_identical_across_ranks(tmp_path) -> None:
    rank0, rank1 = _run(tmp_path, sync=True)
    assert torch.equal(rank0["codebooks"], rank1["codebooks"])
    assert torch.equal(rank0["counts"], rank1["counts"])
    assert torch.equal(rank0["weight"], rank1["weight"])
    assert torch.equal(rank0["output_weight"], rank1["output_weight"])


def test_without_sync_ranks_diverge(tmp_path) -> None:
    """Negative control: the check above would catch unsynchronised EMA statistics."""
    rank0, rank1 = _run(tmp_path, sync=False)
    assert not torch.equal(rank0["codebooks"], rank1["codebooks"])
    assert not torch.equal(rank0["output_weight"], rank1["output_weight"])
