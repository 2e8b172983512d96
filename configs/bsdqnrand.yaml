# Ensemble DQN trained under random perturbations on schedule Xi, no risk term (paper: bsdqnrand).
protagonist:
  num_heads: 10
  risk_lambda: 0.0
schedule:
  perturbation: random
