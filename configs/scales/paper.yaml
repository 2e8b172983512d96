# The paper's sizes (Sec. V-B), pixel observations. Meant for a GPU.
env:
  obs_type: pixels
  num_envs: 16
train:
  total_steps: 1500000
  replay_capacity: 100000    # per learning agent
  frame_capacity: 400000     # 8.5 GB of frames per seed: the protagonist holds its 100k, the adversary
                             # its newest ~36k (all 100k need 1.1M frames, 24 GB; docs/architecture.md)
  chunk_steps: 20000
  snapshot_every: 50000
  checkpoint_every: 100000   # a checkpoint holds the 8.5 GB pixel replay
schedule:
  xi: 550000
