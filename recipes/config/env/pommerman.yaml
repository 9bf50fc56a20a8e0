# @package _global_
# Pommerman OneVsOne 8x8 (competitive), 800 steps; learned against learned, or against SimpleAgent in slot 1.
# Batch shape and PPO options for population training on a 2-core CPU:
#   python recipes/mappo_p2r.py env=pommerman population=10
# Measured (population 10, 2026-12-15, nothing else running): the whole loop at 12.3k frames/s with P2R (median of 3
# runs of 32 iterations, benchmarks/training_speed.py --only pommerman --pommerman-iterations 32 --repeats 3); per
# iteration 1.54 s with method=none, 1.65 s with P2R (its update, 1.1 s every 51,200 frames, beside PPO's epochs;
# benchmarks/pipeline_profile.py). Learned against learned for 3M frames (the suite's cells): ~95% of the games are
# draws, 10-17% wins against SimpleAgent.
# The same options against
# SimpleAgent (population=2 opponent=simple_agent method=none): train win rate 0.20 at 0.4M frames, 0.46 at 1.4M,
# 0.67 at 3M; test 0.70 (14/20 games). With 2 epochs: 10.5k frames/s but the win rate stays near 0.2.
env: pommerman
opponent: population       # population | simple_agent
pommerman:                 # the training reward's shaping; the logged score and win rate stay the env's sparse reward
  timeout_reward: -1.0     # paid to each agent when a game reaches step 800 with both alive (the env's: -1, as dying)
  powerup_reward: 0.0      # paid to an agent for the step it moves onto a power-up
num_envs: 400              # a multiple of population x workers; the per-step costs are shared by more envs
steps_per_batch: 50        # 20,000 frames per iteration (a multiple of the methods' segment_len)
frames: 3_000_000
checkpoint_every: 10       # iterations: a population-10 P2R checkpoint is ~64 MB (its buffer of raw segments)
model:
  obs_scale: 1.0           # the env's FEATURIZED_SCALE already brings every feature to [0, 1]
  critic_input: own        # the observation shows the whole board: the critic reads the actor's input rows
  observation: egocentric  # the board re-read around the agent (1,641 inputs): a rule learnt on one cell holds on
                           # every cell (the README: win rate 0.40 at 2M frames against 0.19 with the flat board)
  matmul_dtype: bfloat16   # the wide input layer dominates: bfloat16 products make PPO ~2.3x faster; the same
                           # curve against SimpleAgent as float32 (0.20 vs 0.22 at 0.66M frames). Only on bfloat16
                           # units (AVX512-BF16/AMX): elsewhere float32, with a warning (matmul_precision.py)
ppo:
  lr: 1.0e-3
  lr_anneal_frames: 0
  epochs: 4
  minibatches: 4
  entropy_coeff: 0.005
