"""Samplers over a :class:`~gneva_data.dataset.GnevaDataset` for epoch-style training.

:class:`ChunkOrderSampler` visits the storage chunks in a seeded random order and the items of
each chunk in shard-position order, so that a reader decompresses and CRC-checks each chunk
once per epoch (the dataset's :class:`~gneva_data.cache.shards.ChunkCache` serves the other
items of the chunk) and reads the shard file in runs. Usage::

    sampler = ChunkOrderSampler(ds, seed=0, block_samples=64)
    loader = DataLoader(ds, batch_size=64, sampler=sampler, collate_fn=ds.collate_fn)
    for epoch in range(epochs):
        sampler.set_epoch(epoch)
        for batch in loader: ...

The order is less random than a full shuffle (a batch holds consecutive samples of a few
blocks, often of one scenario); docs/cache_format.md ("Chunking and random access") says when
to use which.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import numpy as np
from torch.utils.data import Sampler

from gneva_data.dataset import GnevaDataset
from gneva_data.errors import ConfigError


def chunk_blocks(chunk: np.ndarray, position: np.ndarray, block_samples: int) -> list[np.ndarray]:
    """Items grouped into blocks of whole chunks, each block in (chunk, position) order.

    Args:
        chunk: (N,) int64 chunk number of each item (:meth:`GnevaDataset.chunk_ids`).
        position: (N,) int64 position of each item in its shard.
        block_samples: A block takes further consecutive chunks until it has at least this
            many items (1: one block per chunk). With ``block_samples`` > 1 a block may run
            from the end of one shard into the start of the next.

    Returns:
        The blocks, in storage order; together they hold every item exactly once.
    """
    order = np.lexsort((position, chunk))
    sorted_chunk = chunk[order]
    starts = np.flatnonzero(np.r_[True, sorted_chunk[1:] != sorted_chunk[:-1]])
    bounds = [0]
    for s in starts[1:].tolist():
        if s - bounds[-1] >= block_samples:
            bounds.append(s)
    bounds.append(order.shape[0])
    return [order[a:b] for a, b in itertools.pairwise(bounds) if b > a]


class ChunkOrderSampler(Sampler[int]):
    """Every item once per epoch: blocks of chunks in a seeded random order.

    Args:
        dataset: The dataset (its shard readers are opened here to learn the chunks).
        seed: The order of epoch ``e`` is a function of ``(seed, e)`` only.
        block_samples: Consecutive chunks are visited together until a block holds at least
            this many items (:func:`chunk_blocks`); larger blocks read longer runs of a file
            (cold caches), smaller ones give a more random order.
        shuffle_within: Also shuffle the items inside each block (the chunk is still read
            once: the dataset's chunk cache holds it while its items are read).

    Attributes:
        epoch: The epoch whose order the next iteration yields; it is incremented after each
            full iteration, so that successive epochs differ without :meth:`set_epoch`.

    Raises:
        ConfigError: ``block_samples`` < 1.
    """

    def __init__(
        self,
        dataset: GnevaDataset,
        *,
        seed: int = 0,
        block_samples: int = 1,
        shuffle_within: bool = False,
    ) -> None:
        if block_samples < 1:
            raise ConfigError(f"block_samples must be >= 1, found {block_samples}")
        self.seed = int(seed)
        self.epoch = 0
        self.shuffle_within = shuffle_within
        position = dataset.index["position"].to_numpy().astype(np.int64)
        self._blocks = chunk_blocks(dataset.chunk_ids(), position, block_samples)
        self._n = len(dataset)

    def set_epoch(self, epoch: int) -> None:
        """Use the order of ``epoch`` for the next iteration."""
        self.epoch = int(epoch)

    def order(self, epoch: int) -> np.ndarray:
        """(N,) int64 dataset indices of ``epoch``: a permutation of ``0 .. N - 1``."""
        rng = np.random.default_rng([self.seed, int(epoch)])
        if not self._blocks:
            return np.zeros(0, np.int64)
        parts = [self._blocks[b] for b in rng.permutation(len(self._blocks))]
        if self.shuffle_within:
            parts = [rng.permutation(p) for p in parts]
        return np.concatenate(parts).astype(np.int64)

    @property
    def num_blocks(self) -> int:
        """Number of blocks an epoch is made of."""
        return len(self._blocks)

    def __iter__(self) -> Iterator[int]:
        order = self.order(self.epoch)
        yield from order.tolist()
        self.epoch += 1

    def __len__(self) -> int:
        return self._n
