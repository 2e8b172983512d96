"""``python -m rararl_jax.results [RESULTS_DIR] [--readme README.md] [--link L]``: the README's Results section.

Only parses arguments and calls :mod:`rararl_jax.results`; nothing imports it but
``results.py``'s ``__main__`` shim (and the :mod:`rararl_jax.cli` names).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

from rararl_jax.cliutil import guard
from rararl_jax.config import ConfigError


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rararl_jax.results [RESULTS_DIR] [--readme README.md]``: print or put the README's Results section."""
    p = argparse.ArgumentParser(prog="python -m rararl_jax.results",
                                description="Regenerate the README's Results section from a results folder "
                                            "written by reproduce (its results.json and meta.json).")
    p.add_argument("results_dir", nargs="?", default="docs/results")
    p.add_argument("--readme", default=None, help="README to update in place (default: print the section)")
    p.add_argument("--link", default=None, help="how the README links to the folder (default: RESULTS_DIR)")
    args = p.parse_args(argv)

    def go() -> int:
        from rararl_jax import results

        if not (Path(args.results_dir) / "results.json").exists():
            raise FileNotFoundError(f"{args.results_dir} has no results.json (run reproduce into it first)")
        link = args.link or Path(args.results_dir).as_posix()
        if args.readme is None:
            print(results.readme_section(args.results_dir, link), end="")
        else:
            try:
                print(f"updated {results.update_readme(args.readme, args.results_dir, link)}")
            except ValueError as err:
                raise ConfigError(str(err)) from None
        return 0

    return guard(go)


__all__ = ["main"]
