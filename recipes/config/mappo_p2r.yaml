# MAPPO on a population conditioned on embeddings of the partner (Algorithm 1 of the paper).
# Defaults: the headline run, Overcooked Cramped Room with P2R on a 2-core CPU, tuned for the time to a mean sparse
# return >= 200 (many small updates: 128 envs x 50 steps per iteration, 4 epochs of 4 minibatches, lr 5e-3).
# Pick an env family and a representation method by config group (recipes/config/env/, recipes/config/method/):
#   python recipes/mappo_p2r.py env=pommerman method=none frames=2_000_000
defaults:
  - _self_                   # first: an env family's file (env/*.yaml) may set its own batch shape and PPO options
  - env: overcooked          # overcooked | pommerman
  - method: p2r              # p2r | liam | amf | carl | none (unconditioned MAPPO)
  - override hydra/job_logging: stdout

population: 2              # A policies (>= 2); the paper uses 10
seed: 0
init_seeds: null           # e.g. [0,1,2,3,4]: the policies' initial weights in 5 equal groups, group g drawn from seed g
                           # alone (appendix B.3: 10 agents from 5 seeds, 2 per seed); null: all from `seed`
device: cpu
threads: 1                 # torch intra-op threads; 1 is fastest for these small batched ops on a shared CPU
overlap_representation: true  # the method's update beside the loop, the same results as false: P2R/AMF/CARL's in a
                           # second thread beside PPO's epochs; LIAM's in a second process, fed each chunk of the
                           # batch as it is collected (in-process collector); a second free core hides its cost
frames: 3_072_000          # env frames (steps x envs); a multiple of num_envs * steps_per_batch
num_envs: 128              # in total, split over collector workers; a multiple of population (x workers)
steps_per_batch: 50        # per env per iteration; a multiple of the methods' segment_len (50)
checkpoint_every: 1        # iterations (a P2R checkpoint is ~4 MB: ~8 ms CPU + the disk's fsync)
snapshots: [0.25, 0.5, 0.75, 1.0]  # fractions of the run at which the policies are kept (<run_dir>/snapshots/)
run_dir: null              # default: runs/<task>-<method>-<time>
resume: null               # a run directory to resume; its own config.yaml is used
logger: csv                # csv | wandb (CSV logs are always written too: the summary and the suite read them)
wandb:
  offline: true            # no account needed; `wandb sync <run_dir>/wandb/offline-run-*` uploads later
  project: torchrl-p2r
collector:
  workers: 0               # 0 or 1: in-process Collector; N > 1: MultiSyncCollector with N worker processes
  backend: local           # local: worker processes here | ray: TorchRL's RayCollector, workers as Ray actors
  ray_address: null        # backend=ray: a cluster's address (ray.init(address=...)); null starts a local Ray instance
model:
  actor_cells: [64, 64]
  critic_cells: [64, 64]
  obs_scale: 0.25          # featurized Overcooked features are small integers; this keeps inputs O(1)
  # joint: own ⊕ partner observation (MAPPO's centralised critic) | own: own observation only. Overcooked's featurized
  # observation already holds both players' blocks and their relative position, so own is the same information
  # at half the critic's input (and the critic reads the actor's input rows)
  critic_input: own
  observation: flat        # flat: the env's observation | egocentric (pommerman): a window centred on the agent
  matmul_dtype: float32    # float32 | bfloat16: the hidden layers' products (bf16 units: several x faster on wide inputs;
                           # without AVX512-BF16/AMX units bfloat16 resolves to float32, matmul_precision.py)
ppo:
  lr: 5.0e-3
  lr_anneal_frames: 1_500_000  # > 0: lr anneals linearly to lr * lr_final_fraction over this many frames, then stays
  lr_final_fraction: 0.1   # (a constant 5e-3 solves as fast but two co-adapted policies may collapse later on)
  epochs: 4
  minibatches: 4
  clip_epsilon: 0.2
  entropy_coeff: 0.01
  critic_coeff: 0.5
  gamma: 0.99
  lmbda: 0.95
  max_grad_norm: 0.5
shaping:
  horizon_frames: 2_000_000  # Overcooked: the shaped reward's weight anneals linearly from 1 to 0 over this many frames
eval:
  episodes_per_policy: 10  # test episodes per policy; the cluster ratio uses those of 5 random policies (the paper's protocol)

hydra:
  run:
    dir: .
  output_subdir: null
