# The paper's sizes (Sec. V-B), pixel observations. Meant for a GPU.
env:
  obs_type: pixels
  num_envs: 16
train:
  total_steps: 1500000
  replay_capacity: 100000
  chunk_steps: 20000
  snapshot_every: 50000
  checkpoint_every: 100000   # a checkpoint holds the 2 GB pixel replay
schedule:
  xi: 550000
