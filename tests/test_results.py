"""The results folder's pages: index.md, results.json and the README's Results section."""

from __future__ import annotations

import os
import re

from rararl_jax import power, report, results
from rararl_jax.cli import results_main
from rararl_jax.claims import summarize_claims
from rararl_jax.config import load_config
from rararl_jax.names import CONFIG_ORDER

# A reproduction in which every claim holds: catastrophe reward per config, per condition.
VALUES = {cfg: {"none": -0.1 * i, "random": -1.0 - 0.1 * i, "adversarial": -2.0 - 0.2 * i}
          for i, cfg in enumerate(reversed(CONFIG_ORDER))}

META = {"scale": "cpu", "seeds": 5, "total_steps": 1_500_000, "xi": 550_000, "episodes": 32,
        "max_steps": 1000, "wall_time_s": 3725.0, "commit": "abc123", "date": "2026-12-16 10:00 UTC",
        "machine": "2 cores", "notes": ["fake data"]}
DESCRIPTIONS = {"none": "no perturbation", "adversarial": "the trained adversary"}


def _rows():
    return [{"config": cfg, "seed": seed, "step": step, "condition": cond, "catastrophe": v + 0.1 * seed,
             "crashed": 0.5, "total_progress": 100.0}
            for cfg, by_cond in VALUES.items() for cond, v in by_cond.items()
            for seed in range(5) for step in (10, 20, 30)]


def _write(out, meta=META):
    out.mkdir(parents=True, exist_ok=True)
    rows = _rows()
    powered = power.powered_table(rows)
    found = summarize_claims(rows)
    results.write_results_json(out, powered=powered, claims=found, meta=meta, descriptions=DESCRIPTIONS)
    png = out / "curves_none.png"
    png.write_bytes(b"\x89PNG fake")
    return results.write_index(out, table=report.table1(rows), claims=found, figures={"curves": str(png)},
                               meta=meta, powered=powered, descriptions=DESCRIPTIONS)


def test_write_index(tmp_path):
    text = open(_write(tmp_path), encoding="utf-8").read()
    assert text.count("- **holds** (at scale `cpu`, below the paper's) —") == 4
    for part in ("## Claims", "## Table 1, powered: mean of the last 3 snapshots", "### Adv. Perturb",
                 "## Table 1 in the paper's form (best over snapshots)", "wall time: 3725 s (1h 02m 05.0s)",
                 "commit: abc123", "fake data", "1,500,000 env steps per run (xi = 550,000)",
                 "32 fixed episodes of 1000 steps", "Holm-corrected", "non-central t"):
        assert part in text, part
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert links == ["curves_none.png"] and not os.path.isabs(links[0])


def test_the_claims_section_carries_every_comparisons_numbers(tmp_path):
    text = open(_write(tmp_path), encoding="utf-8").read()
    claims = text[text.index("## Claims"):text.index("## Table 1, powered")]
    assert ("| claim | comparison (A vs B) | seeds | A - B | 95% t interval | Holm p (one-sided) | "
            "bootstrap 95% (secondary) | seeds for 80% power | result |") in claims
    rows = [r for r in claims.splitlines() if r.startswith("| (")]
    assert len(rows) == 6 + 8 + 4 + 5 and [r[2:5] for r in rows[::5]] == ["(a)", "(a)", "(b)", "(c)", "(d)"]
    # (b)'s bsdqnrand vs bsdqn under random: every seed 0.1 better (no spread): t and bootstrap [0.1, 0.1]
    assert ("| (b) | bsdqnrand (random) vs bsdqn (random) | 5 | +0.10 | [+0.10, +0.10] | < 0.0001 | [+0.10, +0.10] "
            "| 2 | holds |") in rows
    assert "weakest:" in claims and "80% power for all 8: 2 seeds" in claims


def test_a_report_below_the_papers_step_counts_says_so_at_the_top(tmp_path):
    text = open(_write(tmp_path), encoding="utf-8").read()
    note = results.scale_note(META)
    assert note.startswith("Scale `cpu` is below the paper's step counts") and "tested at `paper_state`" in note
    assert text.splitlines()[2] == f"> **{note}**"  # under the title
    at_paper = open(_write(tmp_path / "p", {**META, "scale": "paper_state"}), encoding="utf-8").read()
    assert "below the paper" not in at_paper and at_paper.count("- **holds** —") == 4
    assert results.scale_note({"scale": "paper"}) == ""
    assert "200,000 env steps" in results.scale_note({"scale": "paper_state", "total_steps": 200_000})  # --set
    assert results.scale_note({}).startswith("Scale `unknown`")
    for scale in ("paper", "paper_state"):  # the constant is the presets' step count
        assert load_config("bsdqn", scale).train.total_steps == results.PAPER_TOTAL_STEPS


def test_readme_section_is_regenerated_in_place(tmp_path):
    _write(tmp_path)
    readme = tmp_path / "README.md"
    readme.write_text("# x\n\n## Results\n\nold numbers by hand\n\n## Performance\n\nkept\n")
    results.update_readme(readme, tmp_path)
    once = readme.read_text()
    assert "old numbers" not in once and once.endswith("## Performance\n\nkept\n")
    assert results.README_MARK in once
    assert "--scale cpu --seeds 5" in once and "commit `abc123`" in once
    assert once.count("- **holds** (at scale `cpu`, below the paper's): (") == 4
    assert "> **Scale `cpu` is below the paper's step counts" in once and "Holm p (one-sided)" in once
    assert "| bsdqnadvriskaverse |" in once and "[docs/results/](docs/results/index.md)" in once
    results.update_readme(readme, tmp_path)
    assert readme.read_text() == once  # idempotent


def test_results_cli(tmp_path, capsys):
    assert results_main([str(tmp_path)]) == 2
    assert "no results.json" in capsys.readouterr().err
    _write(tmp_path)
    assert results_main([str(tmp_path), "--link", "docs/results"]) == 0
    assert results.readme_section(tmp_path) in capsys.readouterr().out
    readme = tmp_path / "README.md"
    readme.write_text("# no results section\n")
    assert results_main([str(tmp_path), "--readme", str(readme)]) == 2
    assert "no '## Results' section" in capsys.readouterr().err


def test_the_readme_line_of_a_claim_from_results_json():
    iv = {"mean": -0.17, "lo": -1.24, "hi": 0.9, "n": 16}
    comp = {"better": "bsdqnrand", "better_condition": "random", "worse": "bsdqn", "worse_condition": "random",
            "n": 16, "mean": -0.17, "t": iv, "p_holm": 0.905, "bootstrap": {**iv, "lo": -1.13, "hi": 0.76},
            "seeds_for_power": None, "verdict": "inconclusive"}
    ok = dict(comp, better="bsdqnadv", mean=2.0, p_holm=0.001, seeds_for_power=9, verdict="holds")
    claim = {"claim": "(b) x", "verdict": "inconclusive", "comparisons": [ok, comp], "n": 16, "alpha": 0.05,
             "deciding": "bsdqnrand (random) vs bsdqn (random)", "interval": iv, "bootstrap": comp["bootstrap"],
             "seeds_for_power": None, "power_test": "one-sided"}
    assert results._short_claim(claim) == (
        "1/2 comparisons clear Holm at 0.05, 16 seeds; weakest: bsdqnrand (random) vs bsdqn (random) -0.17, "
        "t [-1.24, +0.90], Holm p 0.905, bootstrap [-1.13, +0.76]; 80% power for all 2: > 1000 seeds")
    assert "against the claim:" in results._short_claim({**claim, "verdict": "does not hold"})
    # results written by the older pooled-bootstrap rule are labelled, not read as this one's
    old = {"claim": "(b) x", "verdict": "holds", "holds": True, "difference": iv, "comparisons": [], "evidence": "e"}
    assert "older pooled-bootstrap rule" in results._short_claim(old) and results.claims_table([old]) == []
