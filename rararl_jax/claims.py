"""The paper's four robustness claims, checked against a Table 1 (:func:`rararl_jax.report.table1`).

Comparisons use "best" catastrophe reward per episode (higher is better).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from rararl_jax.report import ordered_configs

PERTURB_TRAINED = ("bsdqnrand", "bsdqnrandriskaverse", "bsdqnadv", "bsdqnadvriskaverse")
RISK_PAIRS = (("bsdqnrandriskaverse", "bsdqnrand"), ("bsdqnadvriskaverse", "bsdqnadv"))


def _best(table: Mapping, cfg: str, cond: str) -> float | None:
    e = table.get(cfg, {}).get(cond)
    return None if e is None else float(e["best"])


def _majority(wins: int, total: int) -> bool:
    return wins * 2 > total


def _pairwise_claim(table: Mapping, pairs: Sequence[tuple[str, str, str]], claim: str) -> dict:
    """A claim that ``better`` beats ``worse`` (strictly) under ``cond`` for most ``pairs``."""
    parts, wins, total, missing = [], 0, 0, []
    for better, worse, cond in pairs:
        a, b = _best(table, better, cond), _best(table, worse, cond)
        if a is None or b is None:
            name = f"{better if a is None else worse}/{cond}"
            if name not in missing:
                missing.append(name)
            continue
        ok = a > b
        total += 1
        wins += ok
        parts.append(f"{cond}: {better} {a:.2f} {'>' if ok else '<='} {worse} {b:.2f}")
    ev = f"{wins}/{total} comparisons: " + "; ".join(parts) if total else "needed configs missing"
    if missing:
        ev += f" (missing: {', '.join(missing)})"
    return {"claim": claim, "holds": _majority(wins, total) if total else None, "evidence": ev}


def summarize_claims(table: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> list[dict[str, Any]]:
    """Check the paper's four robustness claims against a Table 1.

    Comparisons use "best" catastrophe reward (higher is better). Claims (a)-(c)
    hold when strictly more than half of the available comparisons agree; (d)
    when bsdqnadvriskaverse is strictly better than every other config (a tie
    for the best, e.g. all at 0.00, does not single it out, so it does not hold).

      (a) adversarial perturbation is stronger than random: adversarial < random
          for most configs.
      (b) training with perturbation improves robustness: bsdqnrand, bsdqnadv and
          their risk-averse variants beat bsdqn under random and adversarial tests.
      (c) the risk terms improve robustness: bsdqnrandriskaverse > bsdqnrand and
          bsdqnadvriskaverse > bsdqnadv under random and adversarial tests.
      (d) bsdqnadvriskaverse has the best catastrophe reward under adversarial attack.

    Args:
      table: output of ``table1``.

    Returns:
      Four dicts ``{"claim": str, "holds": bool | None, "evidence": str}``;
      ``holds`` is None when the configs a claim needs are missing.
    """
    pairs_b = [(cfg, "bsdqn", cond) for cond in ("random", "adversarial") for cfg in PERTURB_TRAINED]
    pairs_c = [(risk, plain, cond) for risk, plain in RISK_PAIRS for cond in ("random", "adversarial")]
    return [
        _claim_adversary_stronger(table),
        _pairwise_claim(
            table, pairs_b,
            "(b) Training with perturbation improves robustness (bsdqnrand, bsdqnadv and "
            "their risk-averse variants beat bsdqn under random and adversarial tests)."),
        _pairwise_claim(
            table, pairs_c,
            "(c) The risk terms improve robustness (bsdqnrandriskaverse > bsdqnrand, "
            "bsdqnadvriskaverse > bsdqnadv under random and adversarial tests)."),
        _claim_method_best(table),
    ]


def _claim_adversary_stronger(table: Mapping) -> dict[str, Any]:
    """Claim (a): adversarial catastrophe < random catastrophe for most configs."""
    parts, wins = [], 0
    for cfg in ordered_configs(table):
        adv, rnd = _best(table, cfg, "adversarial"), _best(table, cfg, "random")
        if adv is None or rnd is None:
            continue
        ok = adv < rnd
        wins += ok
        parts.append(f"{cfg}: adv {adv:.2f} {'<' if ok else '>='} random {rnd:.2f}")
    total = len(parts)
    return {
        "claim": "(a) Adversarial perturbation is stronger than random perturbation "
                 "(adversarial catastrophe < random catastrophe for most configs).",
        "holds": _majority(wins, total) if total else None,
        "evidence": (f"{wins}/{total} configs: " + "; ".join(parts)) if total
        else "no config has both random and adversarial results",
    }


def _claim_method_best(table: Mapping) -> dict[str, Any]:
    """Claim (d): bsdqnadvriskaverse strictly best under adversarial attack (a tie does not count)."""
    target = _best(table, "bsdqnadvriskaverse", "adversarial")
    others = {c: _best(table, c, "adversarial") for c in ordered_configs(table)
              if c != "bsdqnadvriskaverse" and _best(table, c, "adversarial") is not None}
    if target is None or not others:
        holds, ev = None, "bsdqnadvriskaverse or every other config lacks adversarial results"
    else:
        best_other = max(others, key=others.get)
        holds = bool(target > others[best_other])
        tie = " (a tie, not a win)" if target == others[best_other] else ""
        ev = (f"bsdqnadvriskaverse {target:.2f} vs best other {best_other} "
              f"{others[best_other]:.2f}{tie}; all: " +
              ", ".join(f"{c} {v:.2f}" for c, v in others.items()))
    return {
        "claim": "(d) bsdqnadvriskaverse has the best catastrophe reward under adversarial attack.",
        "holds": holds,
        "evidence": ev,
    }
