# Ensemble (bootstrapped) DQN, k = 10, no perturbation (paper: bsdqn).
protagonist:
  num_heads: 10
  risk_lambda: 0.0
schedule:
  perturbation: none
