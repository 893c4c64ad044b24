"""The wire front end of a codec: messages, tiles, entropy tables and codebook files.

:class:`CodecWire` wraps one :class:`~.revqom.ReVQomCodec` (the network) and turns its
codes into bytes and back with :mod:`revqom_plugin.bitstream` (numpy only)::

    wire = CodecWire(codec)
    messages = wire.compress(bev)            # one bytes object per agent
    restored = wire.decompress(messages)     # [N, C, H, W], what a receiver reconstructs

The entropy tables and the learned context network live here, not in the codec's state
dict, so checkpoints are those of the network; with either, the fingerprint carried by
every message covers them too.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ..bitstream import (
    Assembly,
    CodebookSet,
    ContextNetwork,
    EntropyTables,
    InconsistentMessageError,
    Message,
    MessageError,
    MessageV2,
    TileAssembler,
    decode_message,
    encode_frame,
    encode_message,
    encode_tiles,
    fit_tables,
    load_codebooks,
    save_codebooks,
    with_context_network_file,
)
from .revqom import ReVQomCodec


class CodecWire:
    """Messages of one codec (see the module docstring).

    Args:
        codec: the codec whose codebooks and decoder are used; its codebooks are read
            at every call, so a wire follows the codec through training and loading.

    Attributes:
        entropy_tables: set by :meth:`fit_entropy_tables` or :meth:`import_codebooks`;
            needed for entropy-coded (version 2) messages.
        context_network: set by :meth:`import_context_network`; needed for the
            ``network`` coding (version 2).
    """

    def __init__(self, codec: ReVQomCodec) -> None:
        self.codec = codec
        self.entropy_tables: EntropyTables | None = None
        self.context_network: ContextNetwork | None = None
        self._cached: tuple[tuple[int, int, int], CodebookSet] | None = None

    # ------------------------------------------------------------------ codebook set
    def codebook_set(self) -> CodebookSet:
        """The current codebooks, entropy tables and context network as a :class:`CodebookSet` (numpy).

        Cached until the codebooks change in place (EMA step, ``load_state_dict``,
        :meth:`import_codebooks`) or the tables or the network are replaced.
        """
        codebooks = self.codec.quantizer.codebooks
        key = (codebooks.data_ptr(), codebooks._version, id(self.entropy_tables), id(self.context_network))
        cached = self._cached
        if cached is not None and cached[0] == key and cached[1].tables is self.entropy_tables \
                and cached[1].network is self.context_network:
            return cached[1]
        code_set = CodebookSet(codebooks.detach().cpu().numpy(), self.entropy_tables, self.context_network)
        self._cached = (key, code_set)
        return code_set

    def fingerprint(self) -> bytes:
        """16-byte identity of the current codebooks, and of the entropy tables and the
        context network when there are some (:func:`~revqom_plugin.bitstream.codebook_set_fingerprint`)."""
        return self.codebook_set().fingerprint

    def fit_entropy_tables(self, data: object, smoothing: float = 0.5, context: bool = False,
                           **options: object) -> EntropyTables:
        """Learn entropy tables from code usage and attach them (see :func:`~revqom_plugin.bitstream.fit_tables`).

        ``data``: index maps ([N, n_q, H, W] tensors, e.g. ``codec.encode(features)``, or an
        iterable of them) or usage counts [n_q, K] (e.g. ``quantizer.ema_counts``).
        """
        quantizer = self.codec.quantizer
        self.entropy_tables = fit_tables(
            data, quantizer.codebook_size, quantizer.num_stages, smoothing, context=context, **options  # type: ignore[arg-type]
        )
        return self.entropy_tables

    def import_context_network(self, path: str) -> ContextNetwork:
        """Load a learned context network (``revqom-learned-coding`` writes one beside a
        model) and attach it (:attr:`context_network`; set that to None to detach); returns it.

        Raises:
            CodebookFileError: not a valid context-network file (or one that does not fit).
            CodebookMismatchError: it was fitted on other codebooks than this codec's current ones.
        """
        network = with_context_network_file(self.codebook_set(), path).network
        assert network is not None
        self.context_network = network
        return network

    # ------------------------------------------------------------------ sender
    @torch.no_grad()
    def compress(self, features: torch.Tensor, **options: object) -> list[bytes]:
        """One wire message per agent: [N, C, H, W] -> N byte strings.

        Without options: format version 1 (fixed-rate, all stages). With any of
        ``coding`` (``"fixed"``, ``"entropy"``, ``"context"``, ``"network"``, ``"auto"``), ``num_stages``,
        ``max_bytes`` (per message: the largest stage prefix that fits), ``frame_id``,
        ``agent_ids``: format version 2 (see :meth:`messages_from_indices`).
        """
        num_stages = options.get("num_stages") if options.get("max_bytes") is None else None
        return self.messages_from_indices(self.codec.encode(features, num_stages), **options)  # type: ignore[arg-type]

    def messages_from_indices(
        self,
        indices: torch.Tensor,
        *,
        coding: str | None = None,
        num_stages: int | None = None,
        max_bytes: int | None = None,
        frame_id: int = 0,
        agent_ids: Sequence[int] | None = None,
    ) -> list[bytes]:
        """Serialize [N, s, H, W] codes made by this codec: one message per agent.

        All defaults: version 1 (needs all n_q stages). Otherwise version 2 with
        ``coding`` (default ``"auto"``: the smallest of fixed-rate, order-0, context and
        network coding that the tables and network allow), the first ``num_stages`` stages, or under
        ``max_bytes`` the largest prefix that fits (``BudgetExceededError`` if none).
        """
        array = indices.cpu().numpy()
        if coding is None and num_stages is None and max_bytes is None and frame_id == 0 and agent_ids is None:
            fingerprint = self.fingerprint()
            size, dim = self.codec.quantizer.codebook_size, self.codec.reduced_channels
            return [encode_message(Message(size, dim, fingerprint, agent)) for agent in array]
        code_set = self.codebook_set()
        return [
            encode_frame(agent, code_set, coding=coding or "auto", num_stages=num_stages, max_bytes=max_bytes,
                         frame_id=frame_id, agent_id=agent_id)
            for agent, agent_id in zip(array, _agent_ids(agent_ids, len(array)))
        ]

    def tiles_from_indices(self, indices: torch.Tensor, *, frame_id: int = 0, agent_ids: Sequence[int] | None = None,
                           priority: torch.Tensor | None = None, **options: object) -> list[list[bytes]]:
        """Tiled packets per agent of [N, n_q, H, W] codes; ``priority`` [N, H, W] is each
        agent's pixel importance under a budget (see
        :func:`~revqom_plugin.bitstream.encode_tiles` for it and ``tile_size``, ``coding``,
        ``num_stages``, ``stages_per_packet``, ``max_bytes``, ``fill``, ``bundle_bytes``)."""
        array = indices.cpu().numpy()
        if priority is not None and tuple(priority.shape) != (array.shape[0], *array.shape[2:]):
            raise ValueError(f"priority must be [N, H, W] = [{array.shape[0]}, {array.shape[2]}, {array.shape[3]}], "
                             f"got {tuple(priority.shape)}")
        maps = [None] * len(array) if priority is None else list(priority.detach().cpu().numpy())
        code_set = self.codebook_set()
        return [
            encode_tiles(agent, code_set, frame_id=frame_id, agent_id=agent_id, priority=agent_priority,
                         **options)  # type: ignore[arg-type]
            for agent, agent_id, agent_priority in zip(array, _agent_ids(agent_ids, len(array)), maps)
        ]

    @torch.no_grad()
    def compress_tiles(self, features: torch.Tensor, *, frame_id: int = 0, agent_ids: Sequence[int] | None = None,
                       **options: object) -> list[list[bytes]]:
        """[N, C, H, W] features -> tiled packets per agent (:meth:`tiles_from_indices`)."""
        return self.tiles_from_indices(self.codec.encode(features), frame_id=frame_id, agent_ids=agent_ids, **options)

    # ------------------------------------------------------------------ receiver
    def parse(self, data: bytes, codebooks: object | None = None) -> Message | MessageV2:
        """Decode and check one message (version 1 or 2) against this codec's codebooks
        (or ``codebooks``: a set or a registry).

        Raises:
            MessageError: malformed message (see :func:`~revqom_plugin.bitstream.decode_message`).
            CodebookMismatchError: made with other codebooks (or other entropy tables).
            InconsistentMessageError: K, n_q or dim differ from this codec.
        """
        return decode_message(data, codebooks=self.codebook_set() if codebooks is None else codebooks)

    @torch.no_grad()
    def decompress(self, messages: Sequence[bytes]) -> torch.Tensor:
        """Messages of one frame (same H x W) -> [N, C, H, W] features, decoded as one batch.

        Version 2 messages may carry a stage prefix (fewer stages than n_q); they must
        start at stage 0 and cover the whole map (tiles go to :meth:`decompress_tiles`).
        """
        if not messages:
            raise MessageError("no messages to decompress")
        code_set = self.codebook_set()
        parsed = [self.parse(data, code_set) for data in messages]
        sizes = {(m.height, m.width) for m in parsed}
        if len(sizes) != 1:
            raise InconsistentMessageError(f"messages of one batch have different H x W: {sorted(sizes)}")
        for message in parsed:
            if isinstance(message, MessageV2) and (message.tiled or message.stage_start != 0):
                raise InconsistentMessageError("a tile or a message without stage 0 needs decompress_tiles")
        return self.decode_received([m.indices for m in parsed])

    @torch.no_grad()
    def decode_received(self, stage_prefixes: Sequence[np.ndarray]) -> torch.Tensor:
        """Whole-map codes of N agents, each [s_i, H, W] with its own stage prefix ``s_i``,
        -> [N, C, H, W], decoded as one batch (:meth:`~.revqom.ReVQomCodec.decode` when every
        agent sent the same number of stages, else ``decode_partial``)."""
        codec = self.codec
        if len({len(codes) for codes in stage_prefixes}) == 1:
            return codec.decode(torch.from_numpy(np.stack(stage_prefixes)))
        height, width = stage_prefixes[0].shape[1:]
        padded = np.full((len(stage_prefixes), codec.quantizer.num_stages, height, width), -1, dtype=np.int64)
        counts = np.zeros((len(stage_prefixes), height, width), dtype=np.int64)
        for i, codes in enumerate(stage_prefixes):
            padded[i, : len(codes)] = codes
            counts[i] = len(codes)
        return codec.decode_partial(torch.from_numpy(padded), torch.from_numpy(counts))

    def tile_assembler(self, height: int, width: int, **options: object) -> TileAssembler:
        """A :class:`~revqom_plugin.bitstream.TileAssembler` for this codec's codebook set."""
        return TileAssembler(self.codebook_set(), height, width, **options)  # type: ignore[arg-type]

    @torch.no_grad()
    def decode_assembly(self, assembly: Assembly) -> tuple[torch.Tensor, torch.Tensor]:
        """(features [1, C, H, W], valid [1, H, W] bool) of an assembled frame. Invalid
        pixels hold the decoder's output for a zero vector; replace them with
        :func:`~revqom_plugin.codec.resilience.fallback_invalid`."""
        indices = torch.from_numpy(assembly.indices)[None]
        counts = torch.from_numpy(assembly.stage_counts)[None]
        if indices.shape[1] == 0:  # nothing arrived and the stage count is unknown
            indices = torch.zeros(1, 1, *counts.shape[1:], dtype=torch.long)
        return self.codec.decode_partial(indices, counts), torch.from_numpy(assembly.valid)[None]

    @torch.no_grad()
    def decompress_tiles(self, packets: Sequence[bytes], height: int, width: int,
                         **options: object) -> tuple[torch.Tensor, torch.Tensor, Assembly]:
        """Whatever tiles of one agent's frame arrived -> (features [1, C, H, W], valid
        [1, H, W], the :class:`~revqom_plugin.bitstream.Assembly`). Bad packets are
        counted, never raised."""
        assembler = self.tile_assembler(height, width, **options)
        for data in packets:
            assembler.add(data)
        assembly = assembler.result()
        features, valid = self.decode_assembly(assembly)
        return features, valid, assembly

    # ------------------------------------------------------------------ deployment
    def export_codebooks(self, path: str, metadata: dict[str, str] | None = None) -> bytes:
        """Write the codebooks (and entropy tables, if any) to a safetensors file; returns
        the fingerprint."""
        return save_codebooks(path, self.codebook_set(), metadata)

    def import_codebooks(self, path: str) -> bytes:
        """Load codebooks (and tables) exported by :meth:`export_codebooks` into the codec;
        returns the fingerprint."""
        loaded = load_codebooks(path)
        self.codec.quantizer.load_codebooks_(torch.from_numpy(loaded.codebooks))
        self.entropy_tables = loaded.tables
        return loaded.fingerprint


def _agent_ids(agent_ids: Sequence[int] | None, count: int) -> list[int]:
    """``agent_ids`` as a list of ``count`` ids (default 0..count-1)."""
    ids = list(range(count)) if agent_ids is None else list(agent_ids)
    if len(ids) != count:
        raise ValueError(f"{len(ids)} agent ids for {count} agents")
    return ids
