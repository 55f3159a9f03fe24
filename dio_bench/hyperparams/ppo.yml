# PPO hyperparameters, keyed by scenario family (rl-baselines3-zoo style). `default` applies to
# every family; a family's entry overrides it key by key; `--hyperparams KEY=VALUE` overrides
# both for one run. The resolved settings are hashed into every trial's id.
default:
  n_envs: 8
  policy: MlpPolicy

gridworld:
  # 2,048 frames per update (8 envs x 256) so that short budgets get many updates; batch 256
  # (SB3: 64) with a doubled learning rate does a quarter of the gradient steps. Measured on
  # gridworld-intermediate, alpha 0, 250k frames, 3 seeds: deployment success 0.83-0.89 and
  # 5,400-5,900 training failures (batch 64, lr 3e-4: 0.84-0.86 and 5,200-5,600, 2 seeds) at
  # about twice the frames per second (docs/performance.md).
  n_envs: 8
  n_steps: 256
  batch_size: 256
  learning_rate: 6.0e-4

highway:
  n_envs: 4
  n_steps: 128
  batch_size: 64
  n_epochs: 10
  learning_rate: 5.0e-4
  gamma: 0.8
