"""Coded size and CPU time of the v2 message codings on synthetic background-dominated maps.

For 1 x H x W maps (default 128 x 128, K = 64, n_q = 3): fixed-rate, order-0 ANS,
context-model ANS and "auto", whole-map and tiled, against the order-0 entropy of the
shipped tables and the empirical entropy of the map. Tables are fitted on other maps of
the same generator (as a deployment would fit them on training data).

    revqom-bench-entropy
    revqom-bench-entropy --p0 0.98 --json results/benchmark_entropy.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np

from ..bitstream import (
    CodebookSet,
    assemble_tiles,
    decode_message,
    encode_frame,
    encode_tiles,
    fit_tables,
    order0_entropy_bits,
)
from ..deploy.synthetic_codes import blob_map, iid_map


def timed(function, repeats: int) -> tuple[object, float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - start)
    return result, statistics.median(times) * 1e3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--codebook_size", type=int, default=64)
    parser.add_argument("--stages", type=int, default=3)
    parser.add_argument("--p0", type=float, default=0.97, help="background share of the i.i.d. maps")
    parser.add_argument("--train_maps", type=int, default=16)
    parser.add_argument("--test_maps", type=int, default=8)
    parser.add_argument("--tile_size", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    k, n_q, size = args.codebook_size, args.stages, args.size
    rng = np.random.default_rng(args.seed)
    books = rng.standard_normal((n_q, k, 16)).astype(np.float32)
    generators = {
        f"iid p0={args.p0}": lambda: iid_map(rng, k, n_q, size, size, p0=args.p0),
        "blobs 3%": lambda: blob_map(rng, k, n_q, size, size),
    }
    pixels = size * size
    rows = []
    for name, make in generators.items():
        tables = fit_tables([make() for _ in range(args.train_maps)], k, n_q, context=True)
        code_set = CodebookSet(books, tables)
        tests = [make() for _ in range(args.test_maps)]
        table_entropy = float(tables.entropy_bits().sum())
        empirical = statistics.mean(order0_entropy_bits(t, k) for t in tests) / pixels
        for coding in ("fixed", "entropy", "context", "auto"):
            sizes, enc, dec = [], [], []
            for target in tests:
                data, t_enc = timed(lambda: encode_frame(target, code_set, coding=coding), args.repeats)
                message, t_dec = timed(lambda: decode_message(data, codebooks=code_set), args.repeats)
                assert np.array_equal(message.indices, target)
                sizes.append(len(data))
                enc.append(t_enc)
                dec.append(t_dec)
            tiled_sizes, tiled_ms = [], []
            for target in tests[:2]:
                packets, t_enc = timed(lambda: encode_tiles(target, code_set, tile_size=args.tile_size, coding=coding), 1)
                assembly, t_dec = timed(lambda: assemble_tiles(packets, code_set, size, size), 1)
                assert assembly.valid.all()
                tiled_sizes.append(sum(len(p) for p in packets))
                tiled_ms.append(t_enc + t_dec)
            bpp = statistics.mean(sizes) * 8 / pixels
            rows.append({
                "maps": name, "coding": coding, "bytes": statistics.mean(sizes), "bpp": bpp,
                "vs_fixed": 8 * ((n_q * pixels * int(np.log2(k)) + 7) // 8 + 54) / 8 / statistics.mean(sizes),
                "table_entropy_bpp": table_entropy, "empirical_order0_bpp": empirical,
                "encode_ms": statistics.median(enc), "decode_ms": statistics.median(dec),
                "tiled_bpp": statistics.mean(tiled_sizes) * 8 / pixels, "tiled_enc_dec_ms": statistics.median(tiled_ms),
                "context_rows": tables.num_context_rows,
            })
    print(f"1 x {size} x {size}, K = {k}, n_q = {n_q} (fixed-rate {n_q * int(np.log2(k))} bpp), "
          f"tables fitted on {args.train_maps} maps, {args.test_maps} test maps, tiles {args.tile_size}x{args.tile_size}\n")
    print("| maps | coding | bytes | bpp (header incl.) | x smaller than fixed | table H0 bpp | empirical H0 bpp "
          "| encode ms | decode ms | tiled bpp | tiled enc+dec ms |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['maps']} | {r['coding']} | {r['bytes']:.0f} | {r['bpp']:.3f} | {r['vs_fixed']:.1f} | "
              f"{r['table_entropy_bpp']:.3f} | {r['empirical_order0_bpp']:.3f} | {r['encode_ms']:.2f} | "
              f"{r['decode_ms']:.2f} | {r['tiled_bpp']:.3f} | {r['tiled_enc_dec_ms']:.1f} |")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(rows, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
