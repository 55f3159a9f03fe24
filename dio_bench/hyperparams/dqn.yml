# DQN hyperparameters, keyed by scenario family (see ppo.yml for the rules).
default:
  n_envs: 1
  policy: MlpPolicy

gridworld:
  n_envs: 8
  learning_rate: 5.0e-4
  buffer_size: 100000
  learning_starts: 5000
  batch_size: 64
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 2000
  exploration_fraction: 0.3
  exploration_final_eps: 0.05

highway:
  n_envs: 1
  learning_rate: 5.0e-4
  buffer_size: 15000
  learning_starts: 200
  batch_size: 32
  gamma: 0.8
  train_freq: 1
  target_update_interval: 50
  exploration_fraction: 0.7
