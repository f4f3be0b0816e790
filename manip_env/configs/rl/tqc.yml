# TQC + HER (sb3-contrib) hyperparameters for the manip_env ids, in rl-baselines3-zoo's format:
#   python -m rl_zoo3.train --algo tqc --env manip_env/PandaReach-v0 --gym-packages manip_env \
#       --conf-file configs/rl/tqc.yml
# Budgets are sized for a small CPU machine (Reach learns in 20k steps); the manipulation tasks
# need far more than these n_timesteps with pure RL (see the README's learning table).
manip_env/PandaReach-v0:
  n_timesteps: !!float 20000
  policy: 'MultiInputPolicy'
  buffer_size: 1000000
  ent_coef: 'auto'
  batch_size: 256
  gamma: 0.95
  learning_rate: !!float 1e-3
  learning_starts: 1000
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(net_arch=[64, 64], n_critics=1)"

manip_env/PandaPush-v0: &her-manipulation
  n_timesteps: !!float 2e5
  policy: 'MultiInputPolicy'
  buffer_size: 1000000
  batch_size: 512
  gamma: 0.95
  learning_rate: !!float 1e-3
  learning_starts: 1000
  tau: 0.05
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(net_arch=[256, 256, 256], n_critics=2)"

manip_env/PandaPick-v0:
  <<: *her-manipulation

manip_env/PandaPickAndPlace-v0:
  <<: *her-manipulation

manip_env/PandaPickAndPlaceObstacle-v0:
  <<: *her-manipulation

manip_env/PandaStack-v0:
  <<: *her-manipulation
  n_timesteps: !!float 1e6
