"""Time our ResidualVQ against vector-quantize-pytorch's, configured identically, on CPU.

Both quantizers get the same codebooks (copied), the same EMA decay (ours: alpha, theirs:
decay = 1 - alpha), no rotation trick, no k-means and no dead-code expiry. Theirs gets its
input already channel-last, [B, H*W, C_r] (its ``accept_image_fmap=True`` path fails in
1.32.0 on 4-D input), so the layout change is not charged to it. Before timing,
the script checks that both give identical indices and identical codebooks after one EMA
training step; then it times, interleaved in one process, inference encode, decode and a
training step (forward, EMA update, backward) and prints a markdown table.

    revqom-bench-codec                      # B=2, C_r=16, 128x128, K=16/64/256
    revqom-bench-codec --json results/bench.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

from ..codec import ResidualVQ
from ..errors import require

# (operation, goal: our speed-up factor at each K, or None)
GOALS = {"encode+decode": {64: 5.0, 256: 3.0}, "train step": {16: 2.0, 64: 2.0, 256: 2.0}}


def build_pair(dim: int, codebook_size: int, stages: int, alpha: float) -> tuple[ResidualVQ, torch.nn.Module]:
    """Our quantizer and vector-quantize-pytorch's, with identical codebooks and EMA state."""
    ReferenceRVQ = require("vector_quantize_pytorch").ResidualVQ

    ours = ResidualVQ(
        dim, codebook_size=codebook_size, num_stages=stages, ema_alpha=alpha,
        kmeans_init=False, dead_code_threshold=0.0,
    )
    theirs = ReferenceRVQ(
        dim=dim, num_quantizers=stages, codebook_size=codebook_size,
        decay=ours.decay, kmeans_init=False, threshold_ema_dead_code=0, rotation_trick=False,
        commitment_weight=1.0,
    )
    with torch.no_grad():
        for stage, layer in enumerate(theirs.layers):
            layer._codebook.embed.copy_(ours.codebooks[stage][None])
            layer._codebook.embed_avg.copy_(ours.ema_sums[stage][None])
            layer._codebook.cluster_size.copy_(ours.ema_counts[stage][None])
    return ours, theirs


def reference_codebooks(theirs: torch.nn.Module) -> torch.Tensor:
    return torch.stack([layer._codebook.embed[0] for layer in theirs.layers])


def channel_last(z: torch.Tensor) -> torch.Tensor:
    """[B, D, H, W] -> [B, H*W, D], the layout the reference quantizer takes."""
    return z.flatten(2).transpose(1, 2).contiguous()


def check_equivalence(ours: ResidualVQ, theirs: torch.nn.Module, z: torch.Tensor) -> dict[str, float]:
    """Indices agreement in eval and codebook difference after one identical training step."""
    ours.eval()
    theirs.eval()
    with torch.no_grad():
        our_indices = ours.encode(z)
        _, their_indices, _ = theirs(channel_last(z))
    batch, _, height, width = z.shape
    their_indices = their_indices.view(batch, height, width, -1).permute(0, 3, 1, 2)
    mismatches = int((our_indices != their_indices).sum())
    ours.train()
    theirs.train()
    ours(z)
    theirs(channel_last(z))
    codebook_diff = float((ours.codebooks - reference_codebooks(theirs)).abs().max())
    return {"index_mismatches": mismatches, "indices": our_indices.numel(), "codebook_max_abs_diff": codebook_diff}


def timed(fn: Callable[[], object]) -> float:
    start = time.perf_counter()
    fn()
    return (time.perf_counter() - start) * 1e3


def benchmark(ours: ResidualVQ, theirs: torch.nn.Module, z: torch.Tensor, repeats: int) -> dict[str, dict[str, float]]:
    """Median milliseconds of each operation, ours and theirs interleaved."""
    ours.eval()
    theirs.eval()
    z_last = channel_last(z)
    with torch.no_grad():
        our_codes = ours.encode(z)
        their_codes = theirs(z_last)[1]
    z_train = z.clone().requires_grad_(True)
    z_last_train = z_last.clone().requires_grad_(True)

    def our_train() -> None:
        out = ours(z_train)
        (out.quantized.square().mean() + out.commit_loss).backward()

    def their_train() -> None:
        quantized, _, loss = theirs(z_last_train)
        (quantized.square().mean() + loss.sum()).backward()

    def in_mode(module: torch.nn.Module, training: bool, fn: Callable[[], object]) -> Callable[[], object]:
        def run() -> object:
            module.train(training)
            if training:
                return fn()
            with torch.no_grad():
                return fn()
        return run

    ops = {
        "encode": (in_mode(ours, False, lambda: ours.encode(z)), in_mode(theirs, False, lambda: theirs(z_last))),
        "decode": (
            in_mode(ours, False, lambda: ours.decode(our_codes)),
            in_mode(theirs, False, lambda: theirs.get_output_from_indices(their_codes)),
        ),
        "train step": (in_mode(ours, True, our_train), in_mode(theirs, True, their_train)),
    }
    samples: dict[str, dict[str, list[float]]] = {op: {"ours": [], "theirs": []} for op in ops}
    for ours_fn, theirs_fn in ops.values():  # warm-up
        ours_fn()
        theirs_fn()
    for _ in range(repeats):
        for op, (ours_fn, theirs_fn) in ops.items():
            samples[op]["ours"].append(timed(ours_fn))
            samples[op]["theirs"].append(timed(theirs_fn))
    result = {op: {who: statistics.median(values) for who, values in row.items()} for op, row in samples.items()}
    result["encode+decode"] = {
        who: result["encode"][who] + result["decode"][who] for who in ("ours", "theirs")
    }
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--dim", type=int, default=16, help="C_r, channels of the quantized vectors")
    parser.add_argument("--size", type=int, default=128, help="H = W of the BEV map")
    parser.add_argument("--codebook_sizes", type=int, nargs="+", default=[16, 64, 256])
    parser.add_argument("--stages", type=int, default=3)
    parser.add_argument("--alpha", type=float, default=0.8, help="paper's EMA alpha (decay = 1 - alpha)")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="also write the measurements here")
    args = parser.parse_args(argv)

    torch.manual_seed(args.seed)
    z = torch.randn(args.batch, args.dim, args.size, args.size)
    print(
        f"CPU, torch {torch.__version__}, {torch.get_num_threads()} threads; B={args.batch}, "
        f"C_r={args.dim}, {args.size}x{args.size}, n_q={args.stages}, alpha={args.alpha}; "
        f"median of {args.repeats} interleaved runs, milliseconds"
    )
    rows, report, failed = [], [], False
    for codebook_size in args.codebook_sizes:
        ours, theirs = build_pair(args.dim, codebook_size, args.stages, args.alpha)
        check = check_equivalence(ours, theirs, z)
        ours, theirs = build_pair(args.dim, codebook_size, args.stages, args.alpha)
        times = benchmark(ours, theirs, z, args.repeats)
        report.append({"K": codebook_size, "check": check, "ms": times})
        print(
            f"K={codebook_size}: index mismatches {check['index_mismatches']}/{check['indices']}, "
            f"codebook max |diff| after one EMA step {check['codebook_max_abs_diff']:.2e}"
        )
        failed |= check["index_mismatches"] > 0 or check["codebook_max_abs_diff"] > 1e-4
        for op in ("encode", "decode", "encode+decode", "train step"):
            speedup = times[op]["theirs"] / times[op]["ours"]
            goal = GOALS.get(op, {}).get(codebook_size)
            verdict = "" if goal is None else (f">= {goal:g}x met" if speedup >= goal else f">= {goal:g}x MISSED")
            rows.append(
                f"| {codebook_size} | {op} | {times[op]['ours']:.2f} | {times[op]['theirs']:.2f} | "
                f"{speedup:.1f}x | {verdict} |"
            )
    print("\n| K | operation | ours ms | vector-quantize-pytorch ms | speed-up | goal |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))
    if failed:
        print("equivalence check FAILED: the two quantizers disagree", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
