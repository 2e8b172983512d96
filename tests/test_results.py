"""The results folder's pages: index.md, results.json and the README's Results section."""

from __future__ import annotations

import os
import re

from rararl_jax import power, report, results
from rararl_jax.cli import results_main
from rararl_jax.claims import summarize_claims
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


def _write(out):
    rows = _rows()
    powered = power.powered_table(rows)
    found = summarize_claims(rows)
    results.write_results_json(out, powered=powered, claims=found, meta=META, descriptions=DESCRIPTIONS)
    png = out / "curves_none.png"
    png.write_bytes(b"\x89PNG fake")
    return results.write_index(out, table=report.table1(rows), claims=found, figures={"curves": str(png)},
                               meta=META, powered=powered, descriptions=DESCRIPTIONS)


def test_write_index(tmp_path):
    text = open(_write(tmp_path), encoding="utf-8").read()
    assert text.count("- **holds** —") == 4
    for part in ("## Claims", "## Table 1, powered: mean of the last 3 snapshots", "### Adv. Perturb",
                 "## Table 1 in the paper's form (best over snapshots)", "wall time: 3725 s (1h 02m 05.0s)",
                 "commit: abc123", "fake data", "1,500,000 env steps per run (xi = 550,000)",
                 "32 fixed episodes of 1000 steps"):
        assert part in text, part
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert links == ["curves_none.png"] and not os.path.isabs(links[0])


def test_readme_section_is_regenerated_in_place(tmp_path):
    _write(tmp_path)
    readme = tmp_path / "README.md"
    readme.write_text("# x\n\n## Results\n\nold numbers by hand\n\n## Performance\n\nkept\n")
    results.update_readme(readme, tmp_path)
    once = readme.read_text()
    assert "old numbers" not in once and once.endswith("## Performance\n\nkept\n")
    assert results.README_MARK in once
    assert "--scale cpu --seeds 5" in once and "commit `abc123`" in once
    assert once.count("- **holds**: (") == 4 and "mean difference" in once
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


def test_the_readme_line_of_an_inconclusive_claim_gives_its_power_estimate():
    from rararl_jax import results as res

    diff = {"mean": -0.93, "lo": -4.8, "hi": 3.1, "n": 5}
    line = res._short_claim({"verdict": "inconclusive", "seeds_needed": 122, "difference": diff})
    assert line == "mean difference -0.93 [-4.80, +3.10] over 5 seeds; about 122 seeds would decide it"
    assert res._short_claim({"verdict": "inconclusive", "seeds_needed": None, "difference": diff}).endswith(
        "; more than 1000 seeds would be needed")
    # decided claims, and results written before the estimate existed, carry none
    assert "seeds" not in res._short_claim({"verdict": "holds", "seeds_needed": None,
                                            "difference": {**diff, "lo": 0.1}}).split("over 5 seeds")[1]
    assert res._short_claim({"verdict": "inconclusive", "difference": diff}).endswith("over 5 seeds")
