# Vanilla DQN: one Q head, no perturbation during training (paper: dqn).
protagonist:
  num_heads: 1
  heads_per_update: 1
  risk_lambda: 0.0
schedule:
  perturbation: none
