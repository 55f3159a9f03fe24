# PPO hyperparameters, keyed by scenario family (rl-baselines3-zoo style). `default` applies to
# every family; a family's entry overrides it key by key; `--hyperparams KEY=VALUE` overrides
# both for one run. The resolved settings are hashed into every trial's id.
default:
  n_envs: 8
  policy: MlpPolicy

gridworld:
  # 2,048 frames per update (16 envs x 128) so that short budgets get many updates; 16 envs
  # share each policy forward pass, and batch 256 (SB3: 64) with a doubled learning rate does a
  # quarter of the gradient steps. Side by side on gridworld-intermediate (one process, 65k
  # frames): 2.27x the frames/s of the earlier settings (8 envs x 256, batch 64, lr 3e-4);
  # at the full budget (alpha 0, 5 paired seeds, 1,000 deployment episodes) deployment success
  # 0.86-0.89 against 0.83-0.89 (docs/performance.md).
  n_envs: 16
  n_steps: 128
  batch_size: 256
  learning_rate: 6.0e-4

highway:
  n_envs: 4
  n_steps: 128
  batch_size: 64
  n_epochs: 10
  learning_rate: 5.0e-4
  gamma: 0.8

crossing:
  # parameter sharing: 4 environment copies x n_agents slots, rollouts of 256 steps per slot,
  # minibatches of 256 (docs/crossing.md's sizing runs)
  n_envs: 4
  n_steps: 256
  batch_size: 256
