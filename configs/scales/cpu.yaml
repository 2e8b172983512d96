# State observations and shorter schedules: one config trains to a useful driver
# on a 2-core CPU in minutes. Sizes only; the algorithm is the paper's.
env:
  obs_type: state
  num_envs: 16
  max_steps: 1000
protagonist:
  mlp_features: [128, 128]
  hidden: 256
adversary:
  mlp_features: [128, 128]
  hidden: 256
schedule:
  xi: 120000
train:
  total_steps: 200000
  replay_capacity: 50000
  learning_starts: 2000
  target_period: 1000
  eps_begin: 2000
  eps_finish: 100000
  adversary_eps_begin: 2000    # the adversary's own clock: env steps since its first turn (xi)
  adversary_eps_finish: 40000  # greedy for the last 40k of its 80k steps
  chunk_steps: 10000
  snapshot_every: 20000
eval:
  episodes: 8
  max_steps: 1000
