# Learned ensemble-DQN adversary on Xi, no risk terms in either agent (paper: bsdqnadv, cf. RARL).
protagonist:
  num_heads: 10
  risk_lambda: 0.0
adversary:
  num_heads: 10
  risk_lambda: 0.0
schedule:
  perturbation: adversary
