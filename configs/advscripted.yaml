# Reference, not one of the paper's six: an ensemble-DQN adversary with the settings of
# bsdqnadvriskaverse (k = 10, risk-seeking Q + 0.1 Var, eq. 2) trained against the fixed
# scripted limit driver (rararl_jax.env.scripted_driver), which never learns. Only the
# adversary is carried, updated, checkpointed and snapshotted.
adversary:
  num_heads: 10
  risk_lambda: 0.1
schedule:
  protagonist: scripted
  perturbation: adversary
