"""One long fuzz run over every decoder: 100 000 mutated messages (``-m slow -s``).

Version 1, version 2 (fixed-rate, order-0, context model, whole maps and tiles), tile
bundles (version 3) and random bytes behind the magic, each decoded with the codebook set that made it, with a registry
(lookup by fingerprint or tile prefix) and without codebooks, all at the default limits,
and offered to a :class:`TileAssembler`. Contract: only ``MessageError`` subclasses escape
the decoders, the assembler never raises, and a message (not a bundle) that decodes
re-encodes to the same bytes. The run prints how each decode ended and the slowest single decode.
"""

import gc
import time
from collections import Counter
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from test_bitstream import mutations as v1_mutations
from support.byte_mutations import refix_crc
from test_fuzz_v2 import SETS, mutated_messages

from revqom_plugin.bitstream import (
    MAGIC,
    CodebookRegistry,
    CodebookSet,
    Message,
    MessageError,
    TileAssembler,
    bundle_packets,
    decode_bundle,
    decode_message,
    encode_message,
    encode_tiles,
    is_bundle,
)

CASES = 100_000
PLAIN = CodebookSet(np.random.default_rng(11).standard_normal((2, 16, 4)).astype(np.float32))  # no tables: v1
REGISTRY = CodebookRegistry()
for _name, _set in (("tables-16", SETS[0]), ("tables-4", SETS[1]), ("network-16", SETS[2]), ("plain", PLAIN)):
    REGISTRY.add(_name, _set)
V1_VALID = [
    encode_message(Message(16, 4, PLAIN.fingerprint, np.random.default_rng(h).integers(0, 16, size=(2, h, w))))
    for h, w in ((12, 10), (1, 1), (3, 7))
]


BUNDLES = [(bundle_packets(encode_tiles(np.random.default_rng(3).integers(0, 16, size=(2, 12, 10)), code_set,
                                       tile_size=4, coding=coding), 4, 400)[0], code_set)
           for code_set, coding in ((SETS[0], "fixed"), (SETS[0], "context"), (SETS[2], "network"))]


@st.composite
def mutated_bundles(draw: st.DrawFn) -> tuple[bytes, CodebookSet]:
    """A valid bundle with one to four bytes changed, the CRC recomputed or not."""
    original, code_set = draw(st.sampled_from(BUNDLES))
    data = bytearray(original)
    for _ in range(draw(st.integers(1, 4))):
        data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    return (bytes(refix_crc(data)) if draw(st.booleans()) else bytes(data)), code_set


def fuzz_cases() -> st.SearchStrategy[tuple[bytes, CodebookSet]]:
    """(message bytes, the codebook set it was made with) of every kind."""
    return st.one_of(
        v1_mutations(V1_VALID).map(lambda data: (data, PLAIN)),
        mutated_messages(),
        mutated_bundles(),
        st.binary(max_size=300).map(lambda tail: (MAGIC + b"\x03" + tail, SETS[0])),
        st.binary(max_size=300).map(lambda tail: (MAGIC + b"\x01" + tail, PLAIN)),
        st.binary(max_size=300).map(lambda tail: (MAGIC + b"\x02" + tail, SETS[0])),
    )


class DecodeLog:
    """Per "decoder: outcome": the number of calls and the most CPU time one took; and the
    slowest call overall by CPU time and by wall time (which includes waiting for a core).

    The garbage collector is off during a call, so the times are the decoder's, not those
    of collecting hypothesis's heap."""

    def __init__(self) -> None:
        self.cases = 0
        self.outcomes: Counter[str] = Counter()
        self.most_cpu_by_outcome: Counter[str] = Counter()
        self.slowest_cpu = (0.0, "")
        self.slowest_wall = (0.0, "")

    def timed(self, what: str, data: bytes, decode: Callable[[], object],
              name: Callable[[object], str] = lambda result: "decoded") -> object | None:
        """``decode()``'s result (its outcome called ``name(result)``), or None for a
        MessageError; anything else propagates."""
        gc.disable()
        wall, cpu = time.perf_counter(), time.thread_time()
        try:
            result = decode()
            outcome = name(result)
        except MessageError as error:
            result, outcome = None, type(error).__name__
        finally:
            wall, cpu = time.perf_counter() - wall, time.thread_time() - cpu
            gc.enable()
        key = f"{what}: {outcome}"
        self.outcomes[key] += 1
        self.most_cpu_by_outcome[key] = max(self.most_cpu_by_outcome[key], cpu)
        described = f"{what} of {len(data)} bytes, {outcome}"
        self.slowest_cpu = max(self.slowest_cpu, (cpu, described))
        self.slowest_wall = max(self.slowest_wall, (wall, described))
        return result


def check_every_decoder(log: DecodeLog, data: bytes, code_set: CodebookSet) -> None:
    log.cases += 1
    bundle = is_bundle(data)
    decode = decode_bundle if bundle else decode_message
    for what, codebooks in (("own set", code_set), ("registry", REGISTRY), ("no codebooks", None)):
        message = log.timed(what, data, lambda: decode(data, codebooks=codebooks))
        if message is not None and not bundle:
            reference = REGISTRY.resolve(message.fingerprint) if codebooks is REGISTRY else codebooks
            assert encode_message(message, reference) == data
    assembler = TileAssembler(REGISTRY, 12, 10)
    accepted = log.timed("assembler", data, lambda: assembler.add(data), lambda used: "accepted" if used else "refused")
    assert accepted in (True, False) and assembler.result().valid.shape == (12, 10)


@pytest.mark.slow
def test_fuzz_every_decoder_100k_messages(capsys: pytest.CaptureFixture[str]) -> None:
    log = DecodeLog()

    @settings(max_examples=CASES, deadline=None, suppress_health_check=list(HealthCheck))
    @given(fuzz_cases())
    def run(case: tuple[bytes, CodebookSet]) -> None:
        check_every_decoder(log, *case)

    start = time.perf_counter()
    run()
    wall = time.perf_counter() - start
    with capsys.disabled():
        print(f"\n{log.cases} mutated messages in {wall:.0f} s; slowest single decode: "
              f"{log.slowest_cpu[0] * 1000:.1f} ms of CPU ({log.slowest_cpu[1]}), "
              f"{log.slowest_wall[0] * 1000:.1f} ms of wall time ({log.slowest_wall[1]})")
        for outcome, count in sorted(log.outcomes.items()):
            print(f"  {outcome}: {count}, at most {log.most_cpu_by_outcome[outcome] * 1000:.1f} ms of CPU")
    assert log.cases >= CASES
