# Seconds: for tests and a first look. Every phase (protagonist-only, perturbation,
# adversary updates) still happens.
env:
  obs_type: state
  num_envs: 4
  max_steps: 60  # smoke: seconds-long test runs, so episodes must end inside them
protagonist:
  mlp_features: [16]
  hidden: 16
adversary:
  mlp_features: [16]
  hidden: 16
schedule:
  xi: 160
train:
  total_steps: 480
  replay_capacity: 480
  learning_starts: 64
  batch_size: 8
  target_period: 40
  eps_begin: 0
  eps_finish: 200
  adversary_eps_begin: 0     # the adversary's own clock: env steps since xi
  adversary_eps_finish: 160
  chunk_steps: 160
  snapshot_every: 160
eval:
  episodes: 2
  max_steps: 60  # smoke: seconds-long test runs, so episodes must end inside them
