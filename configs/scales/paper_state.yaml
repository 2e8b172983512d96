# The paper's schedule and step counts (Sec. V-B) with state observations, sized so that
# `reproduce` runs 6 configs x 5 seeds on a 2-core CPU in under two hours
# (docs/performance.md). Sizes only; the algorithm is the paper's. The MLP torso is sized
# for the 12-float state, not for pixels.
env:
  obs_type: state
  num_envs: 16
  max_steps: 1000
protagonist:
  mlp_features: [64]    # [128] + 128 learns better (83% of the limit driver's progress
  hidden: 64            # against 63%, docs/learning_paper_state.md) but trains ~2x slower:
adversary:              # 6 configs x 5 seeds would take ~2 h instead of ~1 h (docs/performance.md)
  mlp_features: [64]
  hidden: 64
schedule:
  xi: 550000
train:
  total_steps: 1500000
  replay_capacity: 100000     # per learning agent (frames: derived, ~55 MB per seed)
  learning_starts: 10000
  target_period: 1000
  eps_begin: 10000
  eps_finish: 500000
  adversary_eps_begin: 10000   # on the adversary's own clock (env steps since xi):
  adversary_eps_finish: 500000 # greedy from 1.05M, its last 450k steps
  chunk_steps: 50000
  snapshot_every: 50000
  checkpoint_every: 250000
eval:
  episodes: 32
  max_steps: 1000
