"""A batch handed to a method while it is being collected, so that its update can begin before the batch is whole.

    stream = StepStream(keys, chunk_steps=5, consumer=c)   # the last module of the training collection policy
    stream.expect(steps_per_batch)     # the loop, before each batch: the next calls are that batch's steps
    batch = next(collector)            # meanwhile: c.open(buffer) at the first step, c.chunk(start, stop) per chunk
    if stream.take(): ...              # the method's update: the batch went through whole, c has every chunk

Each expected step's ``keys`` go into ``buffer`` ``[*E, steps]`` (shared memory: a consumer in another process
reads it in place): the stream holds the step's tensors, and after every ``chunk_steps`` steps (and the batch's
last) writes the chunk with one stack per key and tells the consumer which steps are complete. The policy's
input at a step holds what the collector stores for that step (its observation, state keys and the actions just
chosen: the same tensors, which the collector too keeps until it stacks the batch), so ``buffer[:, start:stop]``
equals the same slice of the batch the collector then yields (tests/test_step_stream.py). Calls that are not
expected (the collector's spec probe at construction, test episodes) pass through untouched.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey


class StreamConsumer(Protocol):
    def open(self, buffer: TensorDictBase) -> None:
        """A batch begins; its steps will be written into ``buffer`` (the same object while shapes stay)."""

    def chunk(self, start: int, stop: int) -> None:
        """Steps ``start:stop`` of the batch are in the buffer."""

    def close(self) -> None:
        """No more batches."""


class StepStream(TensorDictModuleBase):
    """Writes ``keys`` of each expected step into a shared buffer and tells ``consumer`` when a chunk is complete.

    ``first_step_keys`` (among ``keys``): keys the consumer reads only at a chunk's first step, such as the recurrent
    state a chunk starts from; they are written at chunk starts only, and elsewhere hold no value of this batch.
    """

    def __init__(self, keys: Sequence[NestedKey], chunk_steps: int, consumer: StreamConsumer,
                 first_step_keys: Sequence[NestedKey] = ()):
        super().__init__()
        if not isinstance(chunk_steps, int) or isinstance(chunk_steps, bool) or chunk_steps < 1:
            raise ValueError(f"StepStream chunk_steps must be a positive int, got {chunk_steps!r}")
        as_tuple = lambda k: k if isinstance(k, tuple) else (k,)  # noqa: E731
        self.first_step_keys = {as_tuple(k) for k in first_step_keys}
        unknown = self.first_step_keys - {as_tuple(k) for k in keys}
        if unknown:
            raise ValueError(f"StepStream first_step_keys must be among its keys, got {sorted(unknown)} not in {list(keys)}")
        self.in_keys, self.out_keys = list(keys), []
        self.chunk_steps, self.consumer = chunk_steps, consumer
        self.steps = self.done = 0  # the expected batch's length and the steps of it seen
        self.buffer: TensorDictBase | None = None

    def expect(self, steps: int) -> None:
        """The next ``steps`` calls are one batch's steps, in order."""
        if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
            raise ValueError(f"StepStream.expect needs a positive number of steps, got {steps!r}")
        self.steps, self.done = steps, 0

    @property
    def complete(self) -> bool:
        """Whether every step of the expected batch went through."""
        return self.steps > 0 and self.done == self.steps

    def take(self) -> bool:
        """True once per streamed batch: when every step of the expected batch went through since ``expect``."""
        whole, self.steps, self.done = self.complete, 0, 0
        return whole

    def _allocate(self, tensordict: TensorDictBase, time_dim: int) -> None:
        template = tensordict.select(*self.in_keys, strict=False).unsqueeze(time_dim)
        shape = (*tensordict.shape, self.steps)
        if (self.buffer is None or tuple(self.buffer.shape) != shape
                or set(self.buffer.keys(True, True)) != set(template.keys(True, True))):
            self.buffer = template.expand(*shape).clone().share_memory_()
            groups: dict[tuple, list] = {}  # leaves by parent: one nested lookup per parent and step
            for key in self.buffer.keys(True, True):
                key = key if isinstance(key, tuple) else (key,)
                groups.setdefault(key[:-1], []).append((key[-1], self.buffer.get(key), key in self.first_step_keys, []))
            self.groups = list(groups.items())
        for _, leaves in self.groups:
            for *_, held in leaves:
                held.clear()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.done >= self.steps:
            return tensordict
        time_dim = tensordict.ndim
        if self.done == 0:
            self._allocate(tensordict, time_dim)
            self.consumer.open(self.buffer)
        # The step's tensors are held (the collector keeps them too), and written a chunk at a time: per step and
        # leaf, a copy's call costs more than its bytes
        chunk_start = self.done % self.chunk_steps == 0
        for parent, leaves in self.groups:
            source = tensordict.get(parent) if parent else tensordict
            for name, _, first_only, held in leaves:
                if chunk_start or not first_only:
                    held.append(source.get(name))
        self.done += 1
        if self.done % self.chunk_steps == 0 or self.done == self.steps:
            start = self.done - 1 - (self.done - 1) % self.chunk_steps
            for _, leaves in self.groups:
                for _, leaf, first_only, held in leaves:
                    if first_only:
                        leaf.select(time_dim, start).copy_(held[0])
                    else:
                        torch.stack(held, time_dim, out=leaf.narrow(time_dim, start, self.done - start))
                    held.clear()
            self.consumer.chunk(start, self.done)
        return tensordict

    def close(self) -> None:
        self.consumer.close()
