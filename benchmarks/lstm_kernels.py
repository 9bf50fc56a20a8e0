"""LIAM's LSTM on this CPU: the code the package runs against the alternatives that were tried, side by side.

    python benchmarks/lstm_kernels.py                       # Overcooked's sizes at the recipe's defaults
    python benchmarks/lstm_kernels.py --rows 800 --obs 900  # Pommerman population 10

Rows (milliseconds, median of ``--repeats``, one intra-op thread):

- one update chunk, forward + backward: ``LIAMEncoder.sequence`` (the per-step loop with state resets) against
  ``nn.LSTM`` on the same weights (oneDNN's fused ``mkldnn_rnn_layer`` on CPU; it cannot reset state inside a chunk);
- the chunk's whole LIAM loss, forward + backward: eager against ``torch.compile`` (inductor; compile time apart);
- one Adam step over the loss's parameters: PyTorch's CPU default (a loop per tensor) against ``foreach=True``;
- one collection step of the online encoder (``LIAMEncoder.step``) against its four matrix products alone, and its
  LSTM cell against the fused cells PyTorch has (``nn.LSTM`` for one step, ``torch.lstm_cell``) and against the
  same cell in fewer ops (one gate tensor, one sigmoid over the four gates, tanh as 2σ(2y) − 1).

The sizes default to the recipe's Overcooked defaults: 128 envs x 2 slots = 256 rows, 5-step chunks
(``liam.bptt_steps``), observation 96 + 6 actions, LSTM 128, z 20, decoders 128.
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch
import torch.nn.functional as F

from torchrl_p2r.encoders.liam import LIAMEncoder
from torchrl_p2r.matmul_precision import cpu_summary
from torchrl_p2r.objectives.liam import LIAMLoss


def median_ms(fn, repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rows", type=int, default=256, help="sequences per chunk (envs x learner slots)")
    parser.add_argument("--steps", type=int, default=5, help="steps per chunk (liam.bptt_steps)")
    parser.add_argument("--obs", type=int, default=96, help="observation features")
    parser.add_argument("--actions", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--no-compile", action="store_true", help="skip the torch.compile row (its compile is slow)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    R, T, D, K = args.rows, args.steps, args.obs, args.actions
    encoder = LIAMEncoder(D, K)
    loss = LIAMLoss(encoder)
    own, other = torch.rand(R, T, D), torch.rand(R, T, D)
    prev, other_action = torch.randint(0, K, (R, T)), torch.randint(0, K, (R, T))
    is_init, weight = torch.zeros(R, T, dtype=torch.bool), torch.ones(R, T)
    h0, c0 = torch.zeros(R, encoder.hidden), torch.zeros(R, encoder.hidden)
    x = encoder.features(own, prev, 2)
    rows = []

    def ours_chunk():
        encoder.sequence(own, prev, is_init, h0, c0).sum().backward()

    def onednn_chunk():
        out, _ = encoder.lstm(x.transpose(0, 1), (h0[None], c0[None]))
        encoder.head(out).sum().backward()

    rows.append(("update chunk fwd+bwd: LIAMEncoder.sequence (the package)", median_ms(ours_chunk, args.repeats), ""))
    rows.append(("update chunk fwd+bwd: nn.LSTM (oneDNN fused)", median_ms(onednn_chunk, args.repeats), ""))

    def chunk_loss(own, prev, is_init, h0, c0, other, other_action, weight):
        z = encoder.sequence(own, prev, is_init, h0, c0)
        n = weight.sum()
        obs_err = 0.5 * (loss.observation_decoder(z) - other).square().sum(-1)
        logits = loss.action_decoder(torch.cat([z, other], -1))
        nll = F.cross_entropy(logits.flatten(0, 1), other_action.flatten(), reduction="none").view_as(obs_err)
        return (obs_err * weight).sum() / n + (nll * weight).sum() / n

    inputs = (own, prev, is_init, h0, c0, other, other_action, weight)
    rows.append(("chunk's LIAM loss fwd+bwd: eager (the package)",
                 median_ms(lambda: chunk_loss(*inputs).backward(), args.repeats), ""))
    if not args.no_compile:
        start = time.perf_counter()
        compiled = torch.compile(chunk_loss, dynamic=False)
        compiled(*inputs).backward()
        compile_s = time.perf_counter() - start
        rows.append(("chunk's LIAM loss fwd+bwd: torch.compile (inductor)",
                     median_ms(lambda: compiled(*inputs).backward(), args.repeats), f"compile {compile_s:.1f} s"))

    params = list(loss.parameters())
    for p in params:
        p.grad = torch.randn_like(p)
    for name, kwargs in (("Adam step: CPU default (the package)", {}), ("Adam step: foreach=True", {"foreach": True})):
        optimizer = torch.optim.Adam(params, lr=1e-9, **kwargs)
        rows.append((name, median_ms(optimizer.step, args.repeats), f"{sum(p.numel() for p in params):,} parameters"))

    with torch.no_grad():
        obs0, prev0 = own[:, 0], prev[:, 0]
        rows.append(("online step: LIAMEncoder.step (the package)",
                     median_ms(lambda: encoder.step(obs0, prev0, h0, c0), args.repeats), ""))
        gates_in = torch.cat([obs0, F.one_hot(prev0, K).float()], -1)
        w_ih, w_hh = encoder.lstm.weight_ih_l0, encoder.lstm.weight_hh_l0

        def products():
            torch.addmm(torch.addmm(encoder.lstm.bias_ih_l0, gates_in, w_ih.t()), h0, w_hh.t())
            encoder.embedding(encoder.fc1(h0))

        rows.append(("online step: its four matrix products alone", median_ms(products, args.repeats), ""))
        x0 = encoder.features(obs0, prev0, 1)
        ours = encoder._cell(encoder._input_gates(x0), h0, c0)
        cell_args = (w_ih, w_hh, encoder.lstm.bias_ih_l0, encoder.lstm.bias_hh_l0)

        def one_sigmoid_cell():  # tried on the AMD EPYC, where tanh costs 3.4x sigmoid: tanh(y) = 2σ(2y) − 1
            gates = torch.addmm(encoder.lstm.bias_ih_l0 + encoder.lstm.bias_hh_l0, x0, w_ih.t()).addmm_(h0, w_hh.t())
            gates.narrow(-1, 2 * encoder.hidden, encoder.hidden).mul_(2)  # the cell gate as 2g: one sigmoid for all four
            i, f, g, o = gates.sigmoid_().chunk(4, -1)
            c = torch.addcmul(f * c0, i, g * 2 - 1)
            return o * (torch.sigmoid(c * 2) * 2 - 1), c

        fused = {"online LSTM cell: nn.LSTM, one step (oneDNN)": lambda: encoder.lstm(x0[None], (h0[None], c0[None])),
                 "online LSTM cell: torch.lstm_cell": lambda: torch.lstm_cell(x0, (h0, c0), *cell_args),
                 "online LSTM cell: one gate tensor, one sigmoid, tanh = 2σ(2y) − 1": one_sigmoid_cell}
        rows.append(("online LSTM cell: the package's (input gates + cell)",
                     median_ms(lambda: encoder._cell(encoder._input_gates(x0), h0, c0), args.repeats), ""))
        for name, fn in fused.items():
            out = fn()
            h = out[1][0][0] if isinstance(out[1], tuple) else out[0]
            diff = (h - ours[0]).abs().max().item()
            same = "bit-identical" if torch.equal(h, ours[0]) else f"not bit-identical: max abs diff of h {diff:.1e}"
            rows.append((name, median_ms(fn, args.repeats), same))

    print(f"LIAM's LSTM kernels, {R} rows x {T} steps, observation {D} + {K} actions, LSTM {encoder.hidden}, "
          f"z {encoder.embedding_dim}; 1 thread, median of {args.repeats}; {cpu_summary()}\n")
    print("| what | ms | note |\n|---|---|---|")
    for name, ms, note in rows:
        print(f"| {name} | {ms:.2f} | {note} |")


if __name__ == "__main__":
    main()
