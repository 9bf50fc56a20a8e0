# @package _global_
# P2R (the paper): hyperbolic trajectory encoder, CON/DIS/ENS loss, Riemannian Adam, table route.
# lr, beta and the schedule: benchmarks/representation_quality.py, the encoder trained from scratch on the frozen
# policies of a population-10 Cramped Room run (method=none, tuning seed 100, 3.2M frames), measured on held-out
# test episodes (benchmarks/results/representation_quality.md, sweeps in representation_quality_sweeps.md); chosen
# by the held-out CRPB, the linear probe and the table's consistency, never by the return. Held-out CRPB there:
# ENS 0.12 ± 0.02 at 300 steps (paper 0.22), DIS 0.58 ± 0.07 (paper 0.58), CON pulls everything to the origin.
method: p2r
p2r:
  mode: ens                # con | dis | ens
  embedding_dim: 8
  window: 10               # steps per encoder window (25, 50: CRPB 0.57-0.59 at 1000 steps vs 0.50; beta 1, one seed)
  segment_len: 50          # steps per trajectory fed to the encoder (100: 0.61, 200: 0.51 at 1000 steps vs 0.50;
                           # beta 1, one seed)
  hidden: [64, 64]
  activation: leaky_relu   # eq. 10's φ, which the paper leaves open: relu | leaky_relu | elu | tanh. With ReLU the
  negative_slope: 0.1      # encoder died (AMD EPYC) in 3 of 8 128-iteration headline runs (benchmarks/encoder_collapse.py)
                           # and in 2 of 3 full ones: while the two policies still played alike, CON shrank the
                           # embeddings by switching the first hidden layer's units off until none was on for any
                           # input, and no gradient reaches them again. LeakyReLU(0.1), the one slope tried: 0 of 8
                           # (README, "P2R's encoder dying")
  lr: 1.0e-3               # its own Riemannian Adam. Was 1e-2: at beta 1 the CRPB stays 0.53-0.63 and the probe falls
                           # to 0.24-0.28; at beta 0.1 it reaches 0.13-0.15 by 100 steps, then drifts to 0.19-0.20 at
                           # 1000 (probe 0.45-0.56). At 1e-3: 0.15 at 100, 0.12 at 300, 0.13 at 1000 steps (probe
                           # 0.69-0.73): the steadiest for an encoder trained all run long. 3e-3: between the two.
  beta: 0.1                # eq. 13's weight on the discriminative term; the paper gives none. Was 1.0: CRPB 0.45-0.65,
                           # probe 0.3-0.5 at any lr; 0.3: bimodal over seeds (0.25 or 0.5-0.6 at 1000 steps); 0.2 and
                           # 0.15 get there slower (0.21 and 0.14-0.15 at 1000); 0.05 pulls every embedding to the
                           # origin by 30 steps, as CON alone does. 0.1: 0.11-0.13 at 300 steps over 4 seeds.
                           # Every setting tried puts the table's rows on one line through the origin (top singular
                           # share 1.00, |cos| 1.00): at 0.1 the policies lie well apart along it (probe ~0.7).
  epsilon: 1.0             # eq. 11-12's distance scale; the paper gives none (0.1: no better, beta 1 and beta 0.3)
  mu: 0.1                  # eq. 11's boundary term; the paper gives none (1.0: no better at beta 1). Held-out points
                           # sit at sqrt(c)|z| ~0.77 at the new defaults: not at the boundary
  curvature: 1.0           # the paper's c
  trajectories: 32         # K trajectories per policy per representation step (64: 0.45 at 100-300 steps, 0.39 at 1000
                           # vs 0.52-0.55 and 0.50 at beta 1, one seed, 4x the step time; not retried at beta 0.1)
  steps: 8                 # optimiser steps per representation update: with an update every 51_200 frames, ~400-460
                           # steps in 3.2M frames, past the held-out CRPB's plateau (~300 steps at lr 1e-3). Was 4
                           # steps at 8 updates (32 in a run): CRPB 0.29 and falling at 30 steps
  buffer_capacity: 64      # newest segments kept per policy between updates
  interval_start_frames: 51_200   # frames between representation updates, flat (was 51_200 growing x2 to 409_600:
  interval_growth: 1.0            # 8 updates in 3.2M frames, the table up to 400k frames older than the policies)
  interval_max_frames: 51_200
