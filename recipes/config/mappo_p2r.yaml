# MAPPO on a population conditioned on P2R embeddings of the partner (Algorithm 1 of the paper).
# Defaults: the headline run, Overcooked Cramped Room on a 2-core CPU in under 15 minutes.
# Override anything on the command line: python recipes/mappo_p2r.py env=pommerman frames=2_000_000
env: overcooked            # overcooked | pommerman
layout: cramped_room       # Overcooked: cramped_room | asymmetric_advantages | coordination_ring | forced_coordination | counter_circuit
encoder: p2r               # p2r | none (unconditioned MAPPO)
opponent: population       # pommerman: population | simple_agent
population: 2              # A policies (>= 2); the paper uses 10
seed: 0
device: cpu
threads: 1                 # torch intra-op threads; 1 is fastest for these small batched ops on a shared CPU
frames: 3_072_000          # env frames (steps x envs); a multiple of num_envs * steps_per_batch
num_envs: 128              # in total, split over collector workers; a multiple of population (x workers)
steps_per_batch: 400       # per env per iteration (one Overcooked episode)
checkpoint_every: 1        # iterations
run_dir: null              # default: runs/<env>-<layout>-<encoder>-<time>
resume: null               # a run directory to resume; its own config.yaml is used
logger: csv                # csv | wandb
wandb:
  offline: true
  project: torchrl-p2r
collector:
  workers: 0               # 0 or 1: in-process Collector; N > 1: MultiSyncCollector with N worker processes
model:
  actor_cells: [64, 64]
  critic_cells: [64, 64]
  obs_scale: 0.25          # featurized Overcooked features are small integers; this keeps inputs O(1)
  critic_input: joint      # joint: own ⊕ partner observation (MAPPO's centralised critic) | own: own observation only
  observation: flat        # flat: the env's observation | egocentric (pommerman): a window centred on the agent
ppo:
  lr: 2.5e-3
  epochs: 4
  minibatches: 8
  clip_epsilon: 0.2
  entropy_coeff: 0.01
  critic_coeff: 0.5
  gamma: 0.99
  lmbda: 0.95
  max_grad_norm: 0.5
shaping:
  horizon_frames: 2_000_000  # shaped reward weight anneals linearly from 1 to 0 over this many frames
pommerman:                 # the training reward's shaping; the logged score and win rate stay the env's sparse reward
  timeout_reward: -1.0     # paid to each agent when a game reaches step 800 with both alive (the env's: -1, as dying)
  powerup_reward: 0.0      # paid to an agent for the step it moves onto a power-up
p2r:
  mode: ens                # con | dis | ens
  embedding_dim: 8
  window: 10               # steps per encoder window
  segment_len: 50          # steps per trajectory fed to the encoder
  hidden: [64, 64]
  lr: 1.0e-2               # its own Riemannian Adam, larger than the RL rate (appendix A.2)
  beta: 1.0
  epsilon: 1.0
  mu: 0.1
  curvature: 1.0
  trajectories: 32         # K trajectories per policy per representation step
  steps: 4                 # optimiser steps per representation update
  buffer_capacity: 64      # newest segments kept per policy between updates
  interval_start: 1        # U: iterations between representation updates, growing to interval_max
  interval_growth: 2.0
  interval_max: 8
eval:
  episodes_per_policy: 4   # test episodes per policy for the final embeddings and their CRPB

defaults:
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
