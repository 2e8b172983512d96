"""The paper's Fig. 6 chosen by a rule: the pure choice of the episode, and the figure of a smoke-scale run."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from rararl_jax import evaluate as ev
from rararl_jax import figures, filmstrip
from rararl_jax.rundir import RunDir

# --------------------------------------------------------------------------- the rule, pure


def test_the_rule_picks_the_first_adversary_only_crash():
    adv = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1], [1, 1, 0], [0, 0, 0]])
    rand = np.array([[0, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, 0], [1, 0, 0]])
    c = filmstrip.choose_episode(adv, rand)
    # episode 1: random crashed too; 2 and 3 hold the rule
    assert c == filmstrip.Choice(2, filmstrip.Share(2, 5, 0.4), "rule")
    index, share, rule = c  # (index, share, rule_used)
    assert (index, share.count, share.fraction, rule) == (2, 2, 0.4, "rule")


def test_the_rule_reads_catastrophe_rewards():
    adv = np.array([[0.0, -2.5], [-2.5, 0.0]], np.float32)
    rand = np.array([[-2.5, 0.0], [0.0, 0.0]], np.float32)
    assert filmstrip.choose_episode(adv, rand) == filmstrip.Choice(1, filmstrip.Share(1, 2, 0.5), "rule")


def test_the_fallback_when_no_episode_holds_the_rule():
    adv = np.array([[1, 1, 0], [1, 1, 1], [0, 0, 0], [1, 1, 1]], bool)
    rand = np.array([[1, 0, 0], [1, 0, 0], [0, 0, 0], [0, 1, 0]], bool)
    # no adversary-only crash; margins 1, 2, 0, 2: the first of the most
    assert filmstrip.choose_episode(adv, rand) == filmstrip.Choice(1, filmstrip.Share(0, 4, 0.0), "fallback")
    none = np.zeros((3, 4))
    assert filmstrip.choose_episode(none, none) == filmstrip.Choice(0, filmstrip.Share(0, 3, 0.0), "fallback")
    with pytest.raises(ValueError, match=r"\[E, T\]"):
        filmstrip.choose_episode(np.zeros((2, 3)), np.zeros((2, 4)))


def test_the_strip_ends_right_after_the_crash():
    s = filmstrip.panel_steps(40, 121)
    assert len(s) == 8 and s[0] == 0 and s[-1] == 41 and np.all(np.diff(s) > 0)
    assert list(filmstrip.panel_steps(2, 121)) == [0, 1, 2, 3]
    assert filmstrip.panel_steps(120, 121)[-1] == 120  # capped at the last frame
    assert filmstrip.panel_steps(None, 121)[-1] == 120  # no crash: the whole window
    lead = filmstrip.panel_steps(500, 1001, lead=42)  # a long episode: the lead-up only
    assert list(lead) == [459, 465, 471, 477, 483, 489, 495, 501]
    assert list(filmstrip.panel_steps(10, 1001, lead=42)) == list(filmstrip.panel_steps(10, 1001))


def test_a_caption_goes_under_the_strip(tmp_path):
    rng = np.random.default_rng(0)
    top = rng.integers(0, 256, (12, 84, 84, 3), dtype=np.uint8)
    plain = figures.save_filmstrip_figure(top, top, tmp_path / "plain.png", panel_titles=[f"t={i}" for i in range(12)])
    empty = figures.save_filmstrip_figure(top, top, tmp_path / "empty.png", panel_titles=[f"t={i}" for i in range(12)],
                                          caption="")
    assert open(plain, "rb").read() == open(empty, "rb").read()  # no caption: the figure as before
    long = "True for 3 of 32 episodes (9%). " * 12
    capped = figures.save_filmstrip_figure(top, top, tmp_path / "cap.png", panel_titles=[f"t={i}" for i in range(12)],
                                           caption=long)
    with Image.open(plain) as a, Image.open(capped) as b:
        assert b.size[0] == a.size[0] and b.size[1] > a.size[1] + 30  # wrapped lines under the rows
        below = np.asarray(b.convert("L"))[a.size[1] - 5:]
        assert (below < 128).any()  # text drawn in the added band


# --------------------------------------------------------------------------- the figure, smoke scale


@pytest.fixture(scope="module")
def adv_run(tmp_path_factory):
    """One smoke-scale bsdqnadv run: a learned protagonist and a trained adversary."""
    from rararl_jax.cli import train_main

    path = tmp_path_factory.mktemp("filmstrip") / "bsdqnadv"
    assert train_main(["--config", "bsdqnadv", "--scale", "smoke", "--out", str(path)]) == 0
    return path


def test_paper_filmstrip_on_the_evaluation_episodes(adv_run, tmp_path):
    adversary = ev.final_adversary(adv_run)
    out = filmstrip.paper_filmstrip(adv_run, adversary, tmp_path / "fig6.png")
    config = RunDir(adv_run).config()
    e, steps = config.eval.episodes, config.eval.max_steps  # smoke: the window is the whole evaluation episode
    assert out["steps"] == steps and out["path"] == str(tmp_path / "fig6.png")
    with Image.open(out["path"]) as im:
        im.load()
        assert im.size[0] > 1000
    crashed = {k: np.array(v) for k, v in out["crashed"].items()}
    assert crashed["adversary"].shape == (e,)
    holds = crashed["adversary"] & ~crashed["random"]
    share = out["share"]
    assert share == {"count": int(holds.sum()), "episodes": e, "fraction": holds.mean()}
    assert out["rule"] == ("rule" if holds.any() else "fallback")
    if holds.any():
        assert out["episode"] == int(np.argmax(holds)) and out["random_catastrophes"] == 0
    assert f"True for {share['count']} of {e} episodes ({100 * share['fraction']:.0f}%)" in out["caption"]
    assert ("fallback" in out["caption"]) == (out["rule"] == "fallback")
    if out["crash_step"] is not None:  # the strip ends on the frame right after the crash
        assert 0 <= out["crash_step"] < steps and out["panels"][-1] == out["crash_step"] + 1
        assert out["adversary_catastrophes"] >= 1
    # The same episodes as the evaluation: its crash shares, seed 0 (the first `steps` steps are all of them).
    params = RunDir(adv_run).load_snapshot()["protagonist"]
    lam = ev.run_hparams(RunDir(adv_run), config)["protagonist"].risk_lambda
    evaluator = ev.Evaluator(config, adversary, td_conditions=())
    for cond, name in (("adversarial", "adversary"), ("random", "random")):
        assert evaluator.evaluate(params, cond, lam)[0]["crashed"] == pytest.approx(crashed[name].mean())
