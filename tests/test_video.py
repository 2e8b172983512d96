"""Videos of one evaluation episode: the evaluation's episode, the same frames every time, the CLI."""

from __future__ import annotations

import importlib.util
import warnings

import jax
import numpy as np
import pytest

from rararl_jax import evaluate as ev
from rararl_jax import schedule, video
from rararl_jax.cli import evaluate_main
from rararl_jax.rundir import RunDir

iio = pytest.importorskip("imageio.v3")


@pytest.fixture(scope="module")
def attacked(smoke_runs):
    """bsdqn's last snapshot under bsdqnadvriskaverse's trained adversary (what test_evaluate evaluates)."""
    adversary = ev.load_adversary(str(smoke_runs / "bsdqnadvriskaverse"))
    return smoke_runs / "bsdqn", adversary


def test_the_video_is_the_evaluations_episode_the_same_every_time(attacked):
    run_dir, adversary = attacked
    episodes = []
    for i in (0, 1, 1):
        req = video.check_request(run_dir, adversary=adversary, episode=i)
        assert req.condition == "adversarial" and req.step == RunDir(run_dir).snapshot_list()[-1][0]
        episodes.append(video.record_episode(req))
    frames = [video.compose(e) for e in episodes]
    n = len(episodes[1].speed)  # up to the smoke scale's 60 steps: a car stuck at the wall ends it sooner
    assert 11 < n <= 60 and frames[1].shape == (n, video.HEADER + 336, 672, 3) and frames[1].dtype == np.uint8
    assert video.frames_digest(frames[1]) == video.frames_digest(frames[2])  # the same frames, byte for byte
    assert video.frames_digest(frames[0]) != video.frames_digest(frames[1])  # another start
    # The episodes are the evaluation's: their sums average to what the evaluator reports.
    run = RunDir(run_dir)
    config = run.config()
    params = run.load_snapshot()["protagonist"]
    lam = ev.run_hparams(run, config)["protagonist"].risk_lambda
    (summary,) = ev.Evaluator(config, adversary).evaluate(params, "adversarial", lam)
    for key in ("total_progress", "catastrophe"):
        assert np.mean([e.metrics[key].sum() for e in episodes[:2]]) == pytest.approx(summary[key], rel=1e-4, abs=1e-4)
    # Whose turn: the adversary's after every 10 protagonist actions, on the frame of that step.
    ep, labels = episodes[1], video.frame_labels(episodes[1])
    turns = [t for t, lab in enumerate(labels) if lab["perturber"]]
    assert turns == [t for t in range(n) if t % 11 == 10]
    assert (ep.actors[turns] == schedule.ADVERSARY).all()
    badge = frames[1][:, 30, 8]  # the turn badge: orange on the perturber's frames, green on the others
    assert all(tuple(badge[t]) == (video._ORANGE if t in turns else video._GREEN) for t in range(n))
    # A wall hit at step t marks frame t + 1 (the state it left) with a red frame and counts it.
    hits = np.flatnonzero(ep.metrics["damage"][:-1] > 0) + 1
    marked = [t for t, lab in enumerate(labels) if lab["hit"]]
    assert marked == hits.tolist()
    red = [t for t in range(n) if tuple(frames[1][t, video.HEADER + 2, 100]) == video._RED]
    assert red == marked
    assert labels[-1]["hits"] == int((ep.metrics["damage"][:-1] > 0).sum())
    np.testing.assert_allclose([lab["speed"] for lab in labels], ep.speed)


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # reading the MP4 back starts ffmpeg here
def test_the_cli_writes_gif_mp4_and_one_png_frame(attacked, tmp_path, capsys):
    run_dir, _ = attacked
    common = [str(run_dir), "--adversary", str(run_dir.parent / "bsdqnadvriskaverse"), "--episode", "1"]
    req = video.check_request(run_dir, adversary=attacked[1], episode=1)
    want = video.compose(video.record_episode(req))
    assert evaluate_main([*common, "--video", str(tmp_path / "a.gif")]) == 0
    assert evaluate_main([*common, "--video", str(tmp_path / "b.gif")]) == 0
    assert (tmp_path / "a.gif").read_bytes() == (tmp_path / "b.gif").read_bytes()
    gif = iio.imread(tmp_path / "a.gif")
    assert gif.shape == want.shape
    assert iio.immeta(tmp_path / "a.gif")["duration"] == 100  # ms: 10 fps, the control rate
    out = capsys.readouterr().out
    assert f"frames sha256 {video.frames_digest(want)[:12]}" in out and f"{len(want)} frames at 10 fps" in out
    assert evaluate_main([*common, "--video", str(tmp_path / "f.png"), "--frame", "21"]) == 0
    np.testing.assert_array_equal(iio.imread(tmp_path / "f.png"), want[21])  # lossless: exactly frame 21
    if importlib.util.find_spec("imageio_ffmpeg") is None:
        pytest.skip("imageio-ffmpeg is not installed: no MP4")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert evaluate_main([*common, "--video", str(tmp_path / "c.mp4"), "--fps", "20"]) == 0
    assert not [w for w in caught if "os.fork" in str(w.message)]  # ffmpeg's start is not JAX's business
    mp4 = iio.imread(tmp_path / "c.mp4", plugin="FFMPEG")
    assert mp4.shape == want.shape
    assert np.abs(mp4.astype(int) - want).mean() < 12  # H.264 is lossy, not that lossy


@pytest.mark.parametrize("extra, message", [
    (["--video", "x.avi"], "unknown format .avi"),
    (["--video", "x.gif", "--step", "12345"], "no snapshot at that step"),
    (["--video", "x.gif", "--episode", "2"], "--episode 2: the run has 2 fixed evaluation episodes"),
    (["--video", "x.gif", "--condition", "adversarial"], "needs --adversary"),
    (["--video", "x.gif", "--condition", "storm"], "--condition storm: unknown"),
    (["--video", "x.gif", "--seed", "5"], "--seed 5: not a seed of"),
    (["--video", "x.gif", "--condition", "random", "--adversary", "wall_seeker"], "not of random"),
])
def test_bad_video_input_is_one_error_line_before_anything_runs(smoke_runs, tmp_path, monkeypatch, capsys,
                                                                extra, message):
    monkeypatch.chdir(tmp_path)
    assert evaluate_main([str(smoke_runs / "bsdqn"), *extra]) == 2
    captured = capsys.readouterr()
    lines = [ln for ln in captured.err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], captured.err
    assert captured.out == "" and not list(tmp_path.iterdir())
