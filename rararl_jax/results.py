"""The results folder's pages: ``index.md``, ``results.json``, and the README's Results section.

``reproduce`` writes a results folder (``docs/results/`` when committed):
Table 1 in the paper's form and the powered form, figures, ``curves.jsonl``,
``meta.json`` and, from this module, ``index.md`` (everything on one page:
claims, tables, figures, metadata) and ``results.json`` (the powered table and
the claims, machine-readable). :func:`readme_section` turns a results folder
back into the README's Results section and :func:`update_readme` puts it
there, so the README quotes the committed numbers without hand-copying::

    python -m rararl_jax.results docs/results --readme README.md

(the CLI is :func:`rararl_jax.cli.results_main`).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

from rararl_jax import power, report, stats
from rararl_jax.claims import ALPHA, fmt_p
from rararl_jax.mdtable import markdown_table
from rararl_jax.names import CONDITION_LABELS, ordered_configs
from rararl_jax.rows import is_finite, json_default

README_MARK = ("<!-- Generated from docs/results/ by `python -m rararl_jax.results docs/results "
               "--readme README.md`; edit the generator, not this section. -->")


def _holds_word(c: Mapping[str, Any]) -> str:
    return c.get("verdict") or {True: "holds", False: "does not hold", None: "inconclusive"}[c["holds"]]


def _fmt_wall(v: Any) -> str:
    if not is_finite(v):
        return str(v)
    s = float(v)
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{s:.0f} s ({int(h)}h {int(m):02d}m {sec:04.1f}s)"


def _jsonable(x: Any) -> Any:
    if isinstance(x, tuple) and hasattr(x, "_asdict"):  # an Interval
        return {k: _jsonable(v) for k, v in x._asdict().items()}
    if isinstance(x, Mapping):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return json_default(x) if hasattr(x, "dtype") else x


def write_results_json(out_dir: str | os.PathLike, *, powered: Mapping, claims: Sequence[Mapping],
                       meta: Mapping[str, Any], descriptions: Mapping[str, str] | None = None) -> str:
    """Write ``results.json``: ``{"meta", "conditions", "powered" (csv rows), "claims"}``."""
    path = os.path.join(os.fspath(out_dir), "results.json")
    data = {"meta": dict(meta), "conditions": dict(descriptions or {}),
            "powered": power.powered_csv_rows(powered), "claims": _jsonable(list(claims))}
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=1, default=json_default)
    return path


def _run_line(meta: Mapping[str, Any]) -> str:
    """One sentence: what was run, on what, in how long."""
    parts = [f"scale `{meta.get('scale', '?')}`", f"{meta.get('seeds', '?')} seeds"]
    if "total_steps" in meta:
        parts.append(f"{meta['total_steps']:,} env steps per run (xi = {meta.get('xi', 0):,})")
    if "episodes" in meta:
        parts.append(f"evaluated on {meta['episodes']} fixed episodes of {meta.get('max_steps', '?')} steps "
                     "per snapshot and condition")
    return "; ".join(parts)


def write_index(
    out_dir: str | os.PathLike,
    *,
    table: Mapping[str, Mapping[str, Mapping[str, Any]]],
    claims: Sequence[Mapping[str, Any]],
    figures: Mapping[str, str],
    meta: Mapping[str, Any],
    powered: Mapping[str, Mapping[str, Mapping[str, Any]]] | None = None,
    descriptions: Mapping[str, str] | None = None,
    pages: Mapping[str, str] | None = None,
) -> str:
    """Write ``index.md``: claims, the powered table, Table 1, links to more pages, figures and run metadata.

    Args:
      out_dir: folder of the report, created if needed; figure links are made
        relative to it.
      table: output of :func:`rararl_jax.report.table1` (the paper's form).
      claims: output of :func:`rararl_jax.claims.summarize_claims`.
      figures: caption -> PNG path (absolute, or relative to the cwd).
      meta: run metadata. Known keys: ``date`` (default: now, UTC), ``machine``
        (default: this host), ``wall_time_s`` (seconds) or ``wall_time``,
        ``scale``, ``seeds``, ``notes`` (str or list of str); any other keys
        are listed as they are.
      powered: output of :func:`rararl_jax.power.powered_table`, or None.
      descriptions: condition -> what its perturber is.
      pages: title -> path of a further page of the report (e.g. ``paper_table1.md``,
        ``risk.md``), linked relative to ``out_dir``.

    Returns:
      The path of ``index.md``.
    """
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    meta = dict(meta)
    scale, seeds = meta.get("scale", "unknown"), meta.get("seeds", "unknown")
    lines = ["# RARARL reproduction report", ""]
    note = scale_note(meta)
    if note:
        lines += [f"> **{note}**", ""]
    metadata = _metadata_lines(meta)  # pops date, machine, wall time and notes
    lines += [_run_line({"scale": scale, "seeds": seeds, **meta}) + ".", ""]
    lines += _claims_lines(claims, meta)
    lines += _table_lines(table, powered, descriptions, scale, seeds)
    if pages:
        lines += ["## More", ""]
        for title, p in pages.items():
            rel = os.path.relpath(os.path.abspath(p), os.path.abspath(out_dir)).replace(os.sep, "/")
            lines.append(f"- [{title}]({rel})")
        lines.append("")
    lines += ["## Figures", ""]
    for caption, p in figures.items():
        rel = os.path.relpath(os.path.abspath(p), os.path.abspath(out_dir)).replace(os.sep, "/")
        lines += [f"### {caption}", "", f"![{caption}]({rel})", ""]
    lines += metadata
    path = os.path.join(out_dir, "index.md")
    with open(path, "w", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")
    return path


def _metadata_lines(meta: dict) -> list[str]:
    """The report's Metadata section; pops the keys it formats from ``meta``."""
    date = meta.pop("date", None) or _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    machine = meta.pop("machine", None) or f"{platform.node()} ({platform.platform()}, {os.cpu_count()} CPUs)"
    wall = meta.pop("wall_time_s", None)
    wall = _fmt_wall(wall) if wall is not None else meta.pop("wall_time", "unknown")
    meta.pop("wall_time", None)
    notes = meta.pop("notes", None)
    lines = ["## Metadata", "", f"- date: {date}", f"- machine: {machine}", f"- wall time: {wall}"]
    lines += [f"- {k}: {v}" for k, v in meta.items() if k not in ("date", "machine")]
    if notes:
        lines.append("- notes:")
        lines += [f"  - {n}" for n in ([notes] if isinstance(notes, str) else notes)]
    return lines


PAPER_SCALES = ("paper", "paper_state")  # the scales at the paper's step counts
PAPER_TOTAL_STEPS = 1_500_000  # train.total_steps of configs/scales/paper*.yaml (the paper's)
RULE_TEXT = (
    "Each seed's catastrophe reward averaged over its last {window} snapshots; a comparison is the per-seed "
    "paired difference, tested one-sided (difference > 0) by the paired t test, Holm-corrected across the "
    "claim's comparisons. A claim **holds** when every comparison's Holm-adjusted p is below {alpha:g}, **does "
    "not hold** when some comparison's 95% t interval lies at or below 0, else (and with fewer than {min_seeds} "
    "shared seeds, or with a config missing) **inconclusive**. Bootstrap intervals are secondary: reported, not "
    "deciding. Seeds for 80% power: {power_test}. Rule: `rararl_jax/claims.py`, docs/evaluation.md."
)


def _rule_text(claims: Sequence[Mapping[str, Any]]) -> str:
    """:data:`RULE_TEXT` with the numbers the claims were judged with."""
    c = claims[0]
    return RULE_TEXT.format(window=power.WINDOW, alpha=c.get("alpha", ALPHA), min_seeds=c.get("min_seeds", 5),
                            power_test=c["power_test"])


def scale_note(meta: Mapping[str, Any]) -> str:
    """The sentence a report below the paper's step counts opens with; "" at ``paper`` / ``paper_state``.

    Below: a scale other than :data:`PAPER_SCALES` (or none recorded), or fewer env steps per run
    (``meta["total_steps"]``, e.g. after ``--set``) than :data:`PAPER_TOTAL_STEPS`.
    """
    scale, steps = meta.get("scale", "unknown"), meta.get("total_steps")
    short = isinstance(steps, (int, float)) and steps < PAPER_TOTAL_STEPS
    if scale in PAPER_SCALES and not short:
        return ""
    runs = f"{steps:,} env steps per run" if isinstance(steps, (int, float)) else "step counts not recorded"
    return (f"Scale `{scale}` is below the paper's step counts ({runs}; the paper's: {PAPER_TOTAL_STEPS:,}): "
            "these verdicts are about this scale; the claims are tested at `paper_state`.")


def _verdict(c: Mapping[str, Any], meta: Mapping[str, Any]) -> str:
    """The verdict in bold, and beside it the scale when it is below the paper's."""
    word = f"**{_holds_word(c)}**"
    return word + (f" (at scale `{meta.get('scale', 'unknown')}`, below the paper's)" if scale_note(meta) else "")


def _new_rule(c: Mapping[str, Any]) -> bool:
    """Whether a claim was judged by the t / Holm rule (results written before it carry no ``p_holm``)."""
    return "power_test" in c


def _lohi(iv: Any) -> str:
    """``[lo, hi]`` of an Interval, or of its dict form in results.json."""
    lo, hi = (iv["lo"], iv["hi"]) if isinstance(iv, Mapping) else (iv.lo, iv.hi)
    return f"[{lo:+.2f}, {hi:+.2f}]"


def _n_seeds(n: int | None) -> str:
    return f"> {stats.MAX_SEEDS_NEEDED}" if n is None else str(n)


def claims_table(claims: Sequence[Mapping[str, Any]]) -> list[str]:
    """Every comparison of every claim (t / Holm rule) as markdown table lines; [] if there is none."""
    head = ["claim", "comparison (A vs B)", "seeds", "A - B", "95% t interval", "Holm p (one-sided)",
            "bootstrap 95% (secondary)", "seeds for 80% power", "result"]
    body = []
    for c in claims:
        if not _new_rule(c):
            continue
        tag = c["claim"].split(" ", 1)[0]
        for x in c.get("comparisons") or []:
            one = x["n"] < 2
            body.append([tag, f"{x['better']} ({x['better_condition']}) vs {x['worse']} ({x['worse_condition']})",
                         x["n"], f"{x['mean']:+.2f}", "one seed" if one else _lohi(x["t"]),
                         fmt_p(x['p_holm']), "one seed" if one else _lohi(x["bootstrap"]),
                         _n_seeds(x["seeds_for_power"]), x["verdict"]])
    return markdown_table(head, body, "llrrrrrrl") if body else []


def _short_claim(c: Mapping[str, Any]) -> str:
    """A claim's numbers in one parenthesis: its deciding comparison and the seeds for 80% power."""
    if not _new_rule(c):
        return "judged by the older pooled-bootstrap rule: rerun reproduce"
    comps = c.get("comparisons") or []
    if not comps:
        return "needed configs missing"
    m = len(comps)
    cleared = sum(x["p_holm"] < c.get("alpha", ALPHA) for x in comps)
    out = f"{cleared}/{m} comparisons clear Holm at {c.get('alpha', 0.05):g}, {c['n']} seeds"
    iv = c.get("interval")
    if c.get("deciding") and iv is not None and c["n"] >= 2:
        d = next((x for x in comps if c["deciding"] == f"{x['better']} ({x['better_condition']}) vs "
                  f"{x['worse']} ({x['worse_condition']})"), None)
        numbers = f" {d['mean']:+.2f}, t {_lohi(iv)}, Holm p {fmt_p(d['p_holm'])}," if d else f", t {_lohi(iv)},"
        word = "against the claim" if c.get("verdict") == "does not hold" else "weakest"
        out += f"; {word}: {c['deciding']}{numbers} bootstrap {_lohi(c['bootstrap'])}"
    return out + f"; 80% power for all {m}: {_n_seeds(c.get('seeds_for_power'))} seeds"


def _claims_lines(claims: Sequence[Mapping[str, Any]], meta: Mapping[str, Any]) -> list[str]:
    lines = ["## Claims", ""]
    if claims and all(_new_rule(c) for c in claims):
        lines += [_rule_text(claims), ""]
    for c in claims:
        lines.append(f"- {_verdict(c, meta)} — {c['claim']}  ")
        lines.append(f"  {_short_claim(c)}" if _new_rule(c) else f"  Evidence: {c['evidence']}")
    table = claims_table(claims)
    return lines + ([""] + table if table else []) + [""]


def _table_lines(table, powered, descriptions, scale, seeds) -> list[str]:
    """The powered tables (if any), Table 1 in the paper's form and the test conditions."""
    lines = []
    if powered:
        lines += [f"## Table 1, powered: mean of the last {power.WINDOW} snapshots", "",
                  "Seed mean [95% bootstrap interval over seeds] · share of episodes with a crash. "
                  "Final snapshots and the paper's statistic beside them: below and in "
                  "[table_powered.md](table_powered.md).", "",
                  power.powered_overview_markdown(powered), "",
                  "## Table 1, powered, by test condition", "",
                  power.powered_markdown(powered, descriptions=descriptions)]
    lines += ["## Table 1 in the paper's form (best over snapshots)", "",
              report.table1_markdown(table, report.table1_caption(scale, seeds))]
    if descriptions:
        lines += ["Test conditions:", ""] + [f"- {CONDITION_LABELS.get(c, c)}: {d}"
                                             for c, d in descriptions.items()] + [""]
    return lines


def readme_section(results_dir: str | os.PathLike, link: str = "docs/results") -> str:
    """The README's Results section (without its heading) from a results folder's ``results.json``.

    Args:
      results_dir: a folder written by ``reproduce`` (``results.json``, ``meta.json``).
      link: how the README links to that folder.
    """
    data = json.loads((Path(results_dir) / "results.json").read_text())
    meta = data["meta"]
    wall = meta.get("wall_time_s")
    note = scale_note(meta)
    lines = [README_MARK, ""] + ([f"> **{note}**", ""] if note else []) + [
             f"`python -m rararl_jax.reproduce --scale {meta.get('scale', '?')} --seeds {meta.get('seeds', '?')}` "
             f"({meta.get('date', '?')}, commit `{meta.get('commit', '?')}`) took "
             f"{_fmt_wall(wall) if wall is not None else '?'} with training on {meta.get('machine', '?')}: "
             f"{_run_line(meta)}.", ""]
    claims = data["claims"]
    new = claims and all(_new_rule(c) for c in claims)
    lines += ["**The paper's claims.**" + (" " + _rule_text(claims) if new else ""), ""]
    for c in claims:
        lines.append(f"- {_verdict(c, meta)}: {c['claim']} ({_short_claim(c)})")
    table = claims_table(claims)
    lines += ["", "Every comparison:", ""] + table if table else []
    lines += ["", "**Table 1, powered**: catastrophe reward per episode, mean of the last three snapshots, "
              "seed mean [95% interval over seeds] · share of episodes with a crash; higher is better. "
              "Columns: " + "; ".join(f"{CONDITION_LABELS.get(k, k)}: {v}"
                                      for k, v in data.get("conditions", {}).items()) + ".", ""]
    powered = _powered_from_csv_rows(data["powered"])
    lines += [power.powered_overview_markdown(powered).rstrip(), "",
              f"Final snapshots, the paper's best-over-snapshots form, figures and every comparison: "
              f"[{link}/]({link}/index.md)."]
    return "\n".join(lines) + "\n"


def _powered_from_csv_rows(rows: Sequence[Mapping[str, Any]]) -> dict:
    """The overview's fields of a powered table, back from ``results.json``'s flat rows."""
    out: dict = {}
    for r in rows:
        n = int(r["seeds"])
        out.setdefault(r["config"], {})[r["condition"]] = {
            "last": stats.Interval(r["last"], r["last_lo"], r["last_hi"], n),
            "final": stats.Interval(r["final"], r["final_lo"], r["final_hi"], n),
            "crash_last": r["crash_last"], "crash_final": r["crash_final"]}
    return {c: out[c] for c in ordered_configs(out)}


def update_readme(readme: str | os.PathLike, results_dir: str | os.PathLike, link: str = "docs/results") -> str:
    """Replace the body of the README's ``## Results`` section with :func:`readme_section`; returns the path."""
    path = Path(readme)
    text = path.read_text(encoding="utf-8")
    m = re.search(r"^## Results[ \t]*\n", text, flags=re.M)
    if m is None:
        raise ValueError(f"{path} has no '## Results' section")
    nxt = re.search(r"^## ", text[m.end():], flags=re.M)
    end = m.end() + nxt.start() if nxt else len(text)
    path.write_text(text[:m.end()] + "\n" + readme_section(results_dir, link) + "\n" + text[end:],
                    encoding="utf-8")
    return str(path)


__all__ = ["PAPER_SCALES", "PAPER_TOTAL_STEPS", "README_MARK", "RULE_TEXT", "claims_table", "readme_section",
           "scale_note", "update_readme", "write_index", "write_results_json"]

if __name__ == "__main__":  # ``python -m rararl_jax.results``: the CLI is rararl_jax.results_cli
    from rararl_jax.cliutil import exit_with
    from rararl_jax.results_cli import main

    exit_with(main)
