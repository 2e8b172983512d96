# The paper's schedule and step counts (Sec. V-B) with state observations, sized so that
# `reproduce` runs 6 configs x 5 seeds on a 2-core CPU in about two hours
# (docs/performance.md). Sizes only; the algorithm is the paper's. The MLP torso is sized
# for the 34-float state, not for pixels.
env:
  obs_type: state
  num_envs: 16
  max_steps: 1000
protagonist:                # the torso that keeps a learned driver off the walls at these step counts
  mlp_features: [128, 128]  # (docs/learning_paper_state.md: [64] + 64 and [128, 128] + 256 were
  hidden: 128               # measured beside it); ~2x slower than [64] + 64 (docs/performance.md)
  layer_norm: true          # LayerNorm before each ReLU: halves the unperturbed catastrophe reward
  dueling: true             # heads as V + A - mean A: no more one-snapshot collapses (docs/learning_paper_state.md)
adversary:
  mlp_features: [128, 128]
  hidden: 128
  layer_norm: true
  dueling: true
schedule:
  xi: 550000
train:
  total_steps: 1500000
  replay_capacity: 100000     # per learning agent (frames: derived, ~159 MB per seed)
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
  average_snapshots: 3      # evaluate the weight average of the last 3 snapshots (100k env steps; SWA):
                            # no more one-snapshot collapses (docs/learning_paper_state.md)
