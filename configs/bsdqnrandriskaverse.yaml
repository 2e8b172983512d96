# Random perturbations on Xi, risk-averse protagonist Q - 0.1 Var (paper: bsdqnrandriskaverse).
protagonist:
  num_heads: 10
  risk_lambda: 0.1
schedule:
  perturbation: random
