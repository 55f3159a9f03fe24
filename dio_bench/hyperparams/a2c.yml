# A2C hyperparameters, keyed by scenario family (see ppo.yml for the rules).
default:
  n_envs: 8
  policy: MlpPolicy

gridworld:
  n_envs: 8
  n_steps: 5

highway:
  n_envs: 4
  n_steps: 5
  gamma: 0.8
