"""Forged messages cost bounded memory and time: every header field is checked first.

Each case runs in a fresh interpreter that builds one forged message (header fields chosen
by the forger, payload of the declared length, valid CRC), then decodes it once. Memory
growth is the peak resident size after the decode minus the resident size just before it
(numpy, constriction and all). The peak is the process's ``VmHWM``, reset just before the
decode where the kernel allows it, else an upper bound; ``ru_maxrss`` would not do, since
Linux carries the parent's (pytest's) peak over into the child.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MAX_GROWTH_PER_BYTE = 40  # the bound: peak growth <= 40 x the message size
MAX_SECONDS = 1.0  # the generous bound on one decode (a defect guard, not a speed goal)
MiB = 1 << 20

# Runs in the child: builds the case's message with the documented layouts (docs/bitstream.md).
CHILD = r"""
import gc, json, struct, sys, time, zlib
import numpy as np
from revqom_plugin.bitstream import CodebookSet, EntropyTables, MessageError, decode_message, encode_frame
from revqom_plugin.bitstream import packed_size, quantize_probabilities

case = json.loads(sys.argv[1])
rng = np.random.default_rng(0)


def with_crc(header: bytes, payload_bytes: int, fill) -> bytearray:
    # header + payload (filled in place, no second copy) + CRC
    data = bytearray(len(header) + payload_bytes + 4)
    data[: len(header)] = header
    fill(np.frombuffer(data, dtype=np.uint8, count=payload_bytes, offset=len(header)))
    struct.pack_into("<I", data, len(data) - 4, zlib.crc32(memoryview(data)[:-4]))
    return data


def constant(view):
    view[:] = 0xA5


def random_words(view):
    words = view.view("<u4")
    words[:] = rng.integers(1, 1 << 32, size=words.size, dtype=np.uint32)  # last word non-zero


def entropy_set(k: int) -> CodebookSet:
    # order-0 rows with code 0 at p = 0.9, and a context model without rows (all fall back)
    p = np.full((2, k), 0.1 / (k - 1))
    p[:, 0] = 0.9
    tables = EntropyTables(quantize_probabilities(p), 24, np.zeros((0, 3), np.int32), np.zeros((0, k), np.uint32))
    return CodebookSet(rng.standard_normal((2, k, 4)).astype(np.float32), tables)


options = {}
if case["kind"] == "v1":
    n_q, h, w, bits = case["n_q"], case["h"], case["w"], case["bits"]
    size = packed_size(n_q * h * w, bits)
    header = struct.pack("<4sBBBBHHH16sI", b"RVQM", 1, 0, bits, n_q, 16, h, w, bytes(16), size)
    data = with_crc(header, size, constant)
    if case.get("receiver"):
        options["codebooks"] = CodebookSet(rng.standard_normal((3, 64, 16)).astype(np.float32))
else:
    ns, h, w, bits = case["ns"], case["h"], case["w"], case["bits"]
    flags = {"fixed": 0, "entropy": 1, "context": 3}[case["coding"]]
    code_set = entropy_set(1 << bits)
    fingerprint = code_set.fingerprint if flags else bytes(16)
    size = case["payload"] if flags else packed_size(ns * h * w, bits)
    header = struct.pack("<4sBBBBBBHHHHHHHIH16sI", b"RVQM", 2, flags, bits, 2 if flags else ns, 0, ns, 4,
                         h, w, 0, 0, h, w, 0, 0, fingerprint, size)
    data = with_crc(header, size, random_words if flags else constant)
    if flags:
        options["codebooks"] = code_set
        decode_message(encode_frame(np.zeros((2, 4, 4), np.int64), code_set, coding=case["coding"]),
                       codebooks=code_set)  # warm-up: imports constriction, builds the models
if "max_symbols" in case:
    options["max_symbols"] = case["max_symbols"]

def status_bytes(field: str) -> int:
    with open("/proc/self/status") as handle:
        line = next(line for line in handle if line.startswith(field + ":"))
    return int(line.split()[1]) * 1024


gc.collect()
try:  # reset the peak (VmHWM) to the current resident size, where the kernel allows it
    with open("/proc/self/clear_refs", "w") as handle:
        handle.write("5")
except OSError:
    pass
resident_before = status_bytes("VmRSS")
start = time.perf_counter()
try:
    message = decode_message(data, **options)
    outcome = f"decoded {message.indices.dtype}"
except MessageError as error:
    outcome = f"{type(error).__name__}: {error}"[:120]
seconds = time.perf_counter() - start
growth = status_bytes("VmHWM") - resident_before
print(json.dumps({"growth": growth, "bytes": len(data), "seconds": seconds, "outcome": outcome}))
"""

CASES = {
    # version 1, 1-bit indices: refused by the symbol limit before anything is allocated
    "v1 4 MiB 1-bit": dict(kind="v1", n_q=8, h=2048, w=2048, bits=1, expect="MessageTooLargeError"),
    "v1 16 MiB 1-bit": dict(kind="v1", n_q=32, h=2048, w=2048, bits=1, expect="MessageTooLargeError"),
    # ... and with the limit lifted, unpacked straight into uint8 (8 bytes per payload byte)
    "v1 4 MiB 1-bit, no symbol limit": dict(kind="v1", n_q=8, h=2048, w=2048, bits=1, max_symbols=1 << 30,
                                            expect="decoded uint8"),
    # the receiver's codebooks (K = 64, n_q = 3, dim = 16) are checked before unpacking
    "v1 4 MiB 1-bit, receiver codebooks": dict(kind="v1", n_q=8, h=2048, w=2048, bits=1, max_symbols=1 << 30,
                                               receiver=True, expect="InconsistentMessageError"),
    # version 2 fixed-rate at the default symbol limit (4 Mi symbols, 512 KiB)
    "v2 fixed 1-bit at the limit": dict(kind="v2", coding="fixed", ns=1, h=2048, w=2048, bits=1,
                                        expect="decoded uint8"),
    "v2 fixed 4 MiB 1-bit, no symbol limit": dict(kind="v2", coding="fixed", ns=8, h=2048, w=2048, bits=1,
                                                  max_symbols=1 << 30, expect="decoded uint8"),
    # entropy-coded (K = 16), 256 KiB of random ANS words declaring 1 Mi symbols: whole
    # stages, and rows of 65535 symbols x 16 probabilities (8 MiB of float64 per row)
    "v2 order-0 256 KiB, 1 Mi symbols": dict(kind="v2", coding="entropy", ns=1, h=1024, w=1024, bits=4,
                                             payload=MiB // 4, expect=""),
    "v2 context 256 KiB, rows of 65535": dict(kind="v2", coding="context", ns=1, h=16, w=0xFFFF, bits=4,
                                              payload=MiB // 4, expect=""),
}


def run_case(case: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(case)], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
@pytest.mark.parametrize("name", list(CASES))
def test_forged_message_memory_is_bounded(name: str) -> None:
    case = CASES[name]
    result = run_case(case)
    ratio = result["growth"] / result["bytes"]
    print(f"{name}: {result['bytes'] / MiB:.2f} MiB message, +{result['growth'] / MiB:.1f} MiB "
          f"({ratio:.1f}x), {result['seconds'] * 1000:.0f} ms, {result['outcome']}")
    assert result["outcome"].startswith(case["expect"])
    assert result["growth"] <= MAX_GROWTH_PER_BYTE * result["bytes"]
    assert result["seconds"] < MAX_SECONDS


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_tiny_entropy_message_costs_at_most_its_output() -> None:
    """A few ANS words may stand for millions of background symbols, so for entropy-coded
    messages the bound is the declared output (1 byte per symbol at K <= 256, within the
    symbol limit) plus a fixed 16 MiB of temporaries, not a multiple of the size."""
    symbols = 1 << 22
    result = run_case(dict(kind="v2", coding="entropy", ns=1, h=2048, w=2048, bits=4, payload=64))
    print(f"64-byte payload, {symbols} symbols: +{result['growth'] / MiB:.1f} MiB, "
          f"{result['seconds'] * 1000:.0f} ms, {result['outcome']}")
    assert result["growth"] <= symbols + 16 * MiB
    assert result["seconds"] < MAX_SECONDS
