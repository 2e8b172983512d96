# The paper's method (RARARL): risk-averse protagonist Q - 0.1 Var, risk-seeking adversary Q + 0.1 Var.
protagonist:
  num_heads: 10
  risk_lambda: 0.1
adversary:
  num_heads: 10
  risk_lambda: 0.1
schedule:
  perturbation: adversary
