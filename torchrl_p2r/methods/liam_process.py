"""LIAM's update in a second process, fed chunk by chunk while its batch is collected (a ``StepStream`` consumer).

Why a process: a thread beside the collection shares the GIL with it, and the update's ~1,000 small ops per chunk
each take it and give it back while the collection's own small ops wait for it (``python
benchmarks/overlap_contention.py``, this 2-core VM: LIAM's collection of a default batch 0.186 s alone, 0.239 s
beside the update in a thread on the other core, 0.175 s beside it in a second process).

What it computes is the sequential loop's update, bit for bit: the child runs ``liam_chunk_step`` on the buffer's
chunks in order, on the parent's own weights and Adam moments, which live in shared memory (the first update is
computed on copies and loaded back, because Adam creates its moments at its first step; from then on nothing is
copied). The parent reads them only once the batch's update is taken (``results``): it stays the authority for
checkpoints, evaluation and the collection's copy of the encoder, and a load into it (a resume) reaches the child
at the next batch.
"""
from __future__ import annotations

import io
import traceback
from collections.abc import Callable

import torch
from tensordict import TensorDictBase

from torchrl_p2r.objectives.liam import LIAMLoss, liam_chunk_step


def _pack(loss: LIAMLoss, optimizer: torch.optim.Optimizer) -> bytes:
    data = io.BytesIO()
    torch.save({"loss": loss.state_dict(), "optimizer": optimizer.state_dict()}, data)
    return data.getvalue()


def _unpack(blob: bytes, loss: LIAMLoss, optimizer: torch.optim.Optimizer) -> None:
    state = torch.load(io.BytesIO(blob), weights_only=True)
    loss.load_state_dict(state["loss"])
    optimizer.load_state_dict(state["optimizer"])


def _adopt(loss: LIAMLoss, optimizer: torch.optim.Optimizer, params: dict, moments: list[dict]):
    """The child computes on the parent's shared tensors from now on: its parameters become them, and a fresh
    optimizer alike holds the parent's moments."""
    loss.load_state_dict(params, assign=True)
    optimizer = type(optimizer)(loss.parameters(), **optimizer.defaults)
    for param, state in zip(loss.parameters(), moments):
        optimizer.state[param] = state
    return optimizer


def _serve(conn, build: Callable[[], tuple[LIAMLoss, torch.optim.Optimizer]], max_grad_norm, threads: int) -> None:
    """The child: answers the parent's messages until the pipe closes (the parent ended, even by kill -9)."""
    torch.set_num_threads(threads)
    loss, optimizer = build()
    buffer = None
    while True:
        try:
            kind, *args = conn.recv()
        except (EOFError, OSError):
            return
        try:
            if kind == "load":
                _unpack(args[0], loss, optimizer)
            elif kind == "adopt":
                optimizer = _adopt(loss, optimizer, *args)
            elif kind == "buffer":
                buffer = args[0]
                buffer = buffer.reshape(-1, buffer.shape[-1])  # [B, T], as the loop's batch
            elif kind == "chunk":
                out = liam_chunk_step(loss, optimizer, buffer[:, args[0]:args[1]], max_grad_norm)
                conn.send(("out", None if out is None else {k: float(v.detach()) for k, v in out.items()}))
            elif kind == "state":
                conn.send(("state", _pack(loss, optimizer)))
        except Exception:  # noqa: BLE001 - the parent raises it, naming the child
            conn.send(("error", traceback.format_exc()))


class LIAMUpdateProcess:
    """The parent's handle: ``open``/``chunk``/``close`` from the stream, ``results`` from ``LIAMMethod.update``.

    Args:
        loss, optimizer: the parent's (authoritative) LIAM loss module and its Adam.
        build: a picklable function building a fresh ``(loss, optimizer)`` alike, in the child.
        max_grad_norm: as ``liam_chunk_step``'s.
    """

    def __init__(self, loss: LIAMLoss, optimizer: torch.optim.Optimizer,
                 build: Callable[[], tuple[LIAMLoss, torch.optim.Optimizer]], max_grad_norm: float | None):
        self.loss, self.optimizer, self.build, self.max_grad_norm = loss, optimizer, build, max_grad_norm
        self.process = self.conn = None
        self.buffer = None  # the buffer the child holds
        self.adopted = None  # the parent's tensors the child computes on (held: an id alone could be reused); None: copies
        self.copied = False  # the child computes the batch on copies, to be loaded back
        self.sent = 0  # chunks sent for the current batch

    def _tensors(self) -> list[torch.Tensor]:
        params = list(self.loss.parameters())
        return params + [t for p in params for t in self.optimizer.state.get(p, {}).values()]

    def _adopted(self) -> bool:
        now = self._tensors()
        return self.adopted is not None and len(now) == len(self.adopted) and all(a is b for a, b in zip(now, self.adopted))

    def _share(self) -> None:
        """Moves the parent's weights and Adam moments to shared memory and has the child compute on them."""
        for tensor in self._tensors():
            tensor.share_memory_()
        params = list(self.loss.parameters())
        self._send("adopt", self.loss.state_dict(), [self.optimizer.state[p] for p in params])
        self.adopted = self._tensors()

    # ----- StreamConsumer ------------------------------------------------------------------------------
    def open(self, buffer: TensorDictBase) -> None:
        if self.sent:  # chunks of an earlier batch changed the weights, and no update took them
            raise RuntimeError(f"LIAM's update process trained {self.sent} chunks of a batch whose update was never "
                               "taken (its collection stopped?); a new batch cannot start from that state")
        if self.process is None:
            context = torch.multiprocessing.get_context("spawn")
            conn, child = context.Pipe()
            process = context.Process(target=_serve, name="liam-update", daemon=True,
                                      args=(child, self.build, self.max_grad_norm, torch.get_num_threads()))
            try:
                process.start()
            except BaseException:  # held only once started: a failed start leaves nothing for close() to join
                conn.close()
                raise
            finally:
                child.close()
            self.process, self.conn = process, conn
        if not self._adopted():  # a new child, or the parent's state was replaced (a load)
            if all(self.optimizer.state.get(p) for p in self.loss.parameters()):
                self._share()
            else:  # no Adam moments yet (a fresh run): this update runs on copies, loaded back after it
                self._send("load", _pack(self.loss, self.optimizer))
                self.adopted, self.copied = None, True
        if buffer is not self.buffer:
            self._send("buffer", buffer)
            self.buffer = buffer
        self.sent = 0

    def chunk(self, start: int, stop: int) -> None:
        self._send("chunk", start, stop)
        self.sent += 1

    def close(self) -> None:
        if self.process is not None:
            self.conn.close()  # the child returns at EOF
            self.process.join(timeout=10)
            if self.process.is_alive():
                self.process.kill()
            self.process = self.conn = self.buffer = self.adopted = None
        self.sent, self.copied = 0, False  # a new child starts from the parent's state

    # ----- the update -----------------------------------------------------------------------------------
    def results(self) -> list[dict | None]:
        """The outputs of the batch's chunks in order (waiting for them); the parent's weights and moments are then
        the updated ones."""
        outs = [self._receive("out") for _ in range(self.sent)]
        self.sent = 0
        if self.copied:
            self._send("state")
            _unpack(self._receive("state"), self.loss, self.optimizer)
            self.copied = False
            self._share()
        return outs

    def _send(self, *message) -> None:
        try:
            self.conn.send(message)
        except (BrokenPipeError, OSError) as err:
            raise RuntimeError(f"LIAM's update process ({self._who()}) is gone: {err}. If it ended at start, the script "
                               "that runs the loop needs its main code under `if __name__ == \"__main__\":` (the "
                               "process is spawned, and spawning re-imports that script); overlap_representation=false "
                               "runs LIAM's update in this process instead") from None

    def _receive(self, kind: str):
        try:
            got, payload = self.conn.recv()
        except (EOFError, OSError):
            raise RuntimeError(f"LIAM's update process ({self._who()}) ended before answering") from None
        if got == "error":  # what it still has to answer is of no use: a later batch starts a fresh one
            self.close()
            raise RuntimeError(f"LIAM's update process failed:\n{payload}")
        if got != kind:
            raise RuntimeError(f"LIAM's update process answered {got!r} where {kind!r} was due")
        return payload

    def _who(self) -> str:
        code = self.process.exitcode if self.process is not None else None
        return f"pid {self.process.pid}, exit code {code}" if self.process is not None else "not started"
