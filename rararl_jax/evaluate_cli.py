"""``python -m rararl_jax.evaluate``: evaluate a run under the test conditions, or film one of its episodes.

* ``python -m rararl_jax.evaluate RUN_DIR [--adversary ADV_RUN_DIR | wall_seeker] [--all-snapshots] [--out F]``
* ``python -m rararl_jax.evaluate RUN_DIR --video OUT.{mp4,gif,png} [--step S] [--condition C] [--episode I]``

Only parses arguments and calls :mod:`rararl_jax.evaluate` and :mod:`rararl_jax.video`; nothing
imports it but ``evaluate.py``'s ``__main__`` shim (and the :mod:`rararl_jax.cli` names).
"""

from __future__ import annotations

import argparse
import json
from typing import Sequence

from rararl_jax.cliutil import guard
from rararl_jax.rundir import RunDir, check_writable_file


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rararl_jax.evaluate RUN_DIR [--adversary ADV_RUN_DIR | wall_seeker] [--video OUT]``."""
    from rararl_jax import evaluate as ev
    from rararl_jax import video

    p = argparse.ArgumentParser(prog="python -m rararl_jax.evaluate",
                                description="Evaluate a trained protagonist under none/random/adversarial "
                                            "perturbation, or (--video) film one of its evaluation episodes.")
    p.add_argument("run_dir")
    p.add_argument("--adversary", default=None,
                   help="run directory whose final adversary attacks, or a scripted adversary: "
                        + ", ".join(ev.SCRIPTED_ADVERSARIES))
    p.add_argument("--all-snapshots", action="store_true", help="evaluate every snapshot, not only the last")
    p.add_argument("--out", default=None, help="JSON output (default RUN_DIR/eval.json)")
    v = p.add_argument_group("video", "film one fixed evaluation episode instead of evaluating: both cameras side "
                                      "by side, whose turn it is, the speed, wall hits marked")
    v.add_argument("--video", default=None, metavar="OUT",
                   help="write OUT.mp4 (needs imageio-ffmpeg), OUT.gif, or OUT.png (one frame, --frame)")
    v.add_argument("--step", type=int, default=None, help="snapshot step (default: the last)")
    v.add_argument("--condition", default=None,
                   help=f"one of {', '.join(video.CONDITIONS)} (default: adversarial with --adversary, else none)")
    v.add_argument("--episode", type=int, default=0, help="index of the fixed evaluation episode (default 0)")
    v.add_argument("--seed", type=int, default=None, help="which of the run's seeds drives (default: its first)")
    v.add_argument("--max-steps", type=int, default=None, help="episode length (default: the config's eval.max_steps)")
    v.add_argument("--fps", type=float, default=video.DEFAULT_FPS,
                   help=f"frames per second (default {video.DEFAULT_FPS}, the control rate: real time)")
    v.add_argument("--frame", type=int, default=0, help="with OUT.png: which frame (default 0)")
    args = p.parse_args(argv)

    def film() -> int:
        from rararl_jax._xla import enable_compilation_cache

        video.check_output(args.video)
        adv = ev.load_adversary(args.adversary) if args.adversary else None
        video.check_request(args.run_dir, step=args.step, condition=args.condition, adversary=adv,
                            episode=args.episode, seed=args.seed, max_steps=args.max_steps)
        enable_compilation_cache()
        res = video.make_video(args.run_dir, args.video, step=args.step, condition=args.condition, adversary=adv,
                               episode=args.episode, seed=args.seed, max_steps=args.max_steps, fps=args.fps,
                               frame=args.frame)
        t = res.totals
        what = f"frame {args.frame} of {res.frames}" if res.path.suffix.lower() == ".png" else \
            f"{res.frames} frames at {args.fps:g} fps"
        print(f"{res.episode.title}: {t['steps']} steps, total progress {t['total_progress']:.1f}, "
              f"catastrophe {t['catastrophe']:.1f}, {t['wall_hits']} wall hits, {t['perturbations']} perturbations")
        print(f"wrote {res.path} ({what}; frames sha256 {res.digest[:12]})")
        return 0

    def go() -> int:
        from rararl_jax._xla import enable_compilation_cache

        if args.video is not None:
            return film()
        # Every input is checked before the evaluation compiles and runs.
        run = RunDir(args.run_dir)
        run.config()  # FileNotFoundError unless it is a run directory
        out = check_writable_file(args.out or run.path / "eval.json")
        adv = ev.load_adversary(args.adversary) if args.adversary else None
        enable_compilation_cache()
        rows = ev.evaluate_run(run.path, adv, all_snapshots=args.all_snapshots)
        out.write_text(json.dumps(rows, indent=1))
        print(ev.format_table(rows))
        print(f"wrote {out}")
        return 0

    return guard(go)


__all__ = ["main"]
