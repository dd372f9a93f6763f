"""``robonet play`` films a trained policy (policy file, train-design directory, run directory); ``render`` stills
show the forward arrow and the terrain's features. Real MuJoCo rendering (EGL on the CPU); skipped where no GL exists."""

import json

import numpy as np
import pytest
from _helpers import needs_gl
from PIL import Image

from robonet import cli
from robonet.envs import ant_v5_design
from robonet.envs.camera import ARROW_RGBA
from robonet.envs.terrains import FEATURE_RGBA
from robonet.evaluation import PPOEvaluator
from robonet.evaluation.film import mp4_writer_available
from robonet.evaluation.networks import save_policy


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory):
    """A policy trained for two tiny PPO batches: enough to be a real policy file."""
    evaluator = PPOEvaluator(num_envs=4, steps_per_env=16, epochs=1, minibatch_size=64, keep_policy=True,
                             env={"max_episode_steps": 50})
    result = evaluator(ant_v5_design(), "flat", budget=128, seed=0)
    assert result.ok, result.error
    return save_policy(tmp_path_factory.mktemp("policy") / "ant.pt", result.policy_state, result)


def _frames(path):
    with Image.open(path) as gif:
        return gif.n_frames, gif.size


def _share_near(image: np.ndarray, rgba, tol: float = 0.05) -> float:
    """Share of lit pixels whose colour is ``rgba``'s up to brightness (lighting scales it, not the ratios)."""
    rgb = image[..., :3].astype(float) + 1e-6
    target = np.asarray(rgba[:3]) / np.linalg.norm(rgba[:3])
    near = np.abs(rgb / np.linalg.norm(rgb, axis=-1, keepdims=True) - target).max(axis=-1) < tol
    return float((near & (rgb.max(axis=-1) > 80)).mean())


@needs_gl
def test_play_a_policy_file_writes_a_gif_of_the_asked_frames(tmp_path, policy_file, capsys):
    out = tmp_path / "walk.gif"
    assert cli.main(["play", str(policy_file), "-o", str(out), "--frames", "6", "--fps", "10", "--size", "96x64",
                     "--quiet"]) == 0
    assert _frames(out) == (6, (96, 64))
    line = capsys.readouterr().out
    assert "wrote" in line and "6 frames, 0.6 s at 10 fps" in line and "on flat" in line


@needs_gl
def test_play_a_train_design_dir_and_a_run_dir(tmp_path, policy_file, capsys):
    train = tmp_path / "train"
    train.mkdir()
    (train / "policy.pt").write_bytes(policy_file.read_bytes())
    assert cli.main(["play", str(train), "-o", str(tmp_path / "a.gif"), "--frames", "3", "--size", "64x48",
                     "--quiet"]) == 0
    run = tmp_path / "run"
    (run / "policies").mkdir(parents=True)
    (run / "policies" / "p.pt").write_bytes(policy_file.read_bytes())
    entry = {"design": json.loads(ant_v5_design().to_json()), "final_return": 1.0, "final_distance": 0.5}
    (run / "summary.json").write_text(json.dumps({"best": [{**entry, "policy": "policies/p.pt"}, entry]}))
    (run / "config.yaml").write_text("experiment: codesign\nterrain: {name: incline}\n")
    assert cli.main(["play", str(run), "-o", str(tmp_path / "b.gif"), "--frames", "3", "--size", "64x48",
                     "--quiet"]) == 0
    assert "on incline" in capsys.readouterr().out          # the run's terrain, not the policy file's
    assert _frames(tmp_path / "b.gif")[0] == 3
    assert cli.main(["play", str(run), "--rank", "2", "-o", str(tmp_path / "c.gif")]) == 2
    assert "design #2 has no saved policy" in capsys.readouterr().err
    assert not (tmp_path / "c.gif").exists()


@pytest.mark.parametrize("args, message", [
    (["nowhere", "-o", "x.gif"], "'nowhere' does not exist; give a run directory, a train-design directory or a policy file"),
    (["POLICY", "-o", "x.avi"], "-o/--output 'x.avi' must end in .gif or .mp4"),
    (["POLICY", "-o", "x.gif", "--frames", "0"], "argument --frames"),
    (["POLICY", "-o", "x.gif", "--fps", "-1"], "'-1' is not allowed; give frames per second in (0, 240]"),
    (["POLICY", "-o", "x.gif", "--size", "big"], "'big' is not allowed; give WIDTHxHEIGHT"),
    (["POLICY", "-o", "x.gif", "--rank", "2"], "--rank 2: a policy file holds one policy"),
    (["POLICY", "-o", "x.gif", "--terrain", "lava"], "unknown terrain 'lava'"),
    (["EMPTY", "-o", "x.gif"], "holds neither summary.json (a finished co-design run) nor policy.pt"),
    (["NOT_A_POLICY", "-o", "x.gif"], "is not a robonet policy file"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, policy_file, capsys, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "EMPTY").mkdir()
    (tmp_path / "NOT_A_POLICY").write_text("hello")
    args = [{"POLICY": str(policy_file)}.get(a, a) for a in args]
    assert cli.main(["play", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not list(tmp_path.glob("x.*"))


@needs_gl
@pytest.mark.skipif(not mp4_writer_available(), reason="imageio-ffmpeg is not installed (a dependency of robonet)")
def test_play_writes_an_h264_mp4_that_reads_back(tmp_path, policy_file, capsys):
    import imageio.v2 as imageio

    out = tmp_path / "walk.mp4"
    assert cli.main(["play", str(policy_file), "-o", str(out), "--frames", "12", "--fps", "10", "--size", "97x64",
                     "--quiet"]) == 0
    assert "12 frames, 1.2 s at 10 fps" in capsys.readouterr().out
    assert not list(tmp_path.glob(".*tmp*")), "a temporary video was left behind"
    with imageio.get_reader(out, format="FFMPEG") as reader:
        meta = reader.get_meta_data()
        frames = [frame for frame in reader]
    assert meta["codec"] == "h264" and meta["fps"] == pytest.approx(10)
    assert meta["size"] == (98, 64)                     # yuv420p wants even sides: an odd one gains a pixel
    assert len(frames) == 12 and frames[0].shape == (64, 98, 3)
    assert np.ptp(frames[0]) > 50, "a blank frame"      # the robot and the floor, not one colour


@pytest.mark.skipif(mp4_writer_available(), reason="an MP4 writer is installed here")
def test_mp4_without_a_writer_says_so_in_one_line(tmp_path, policy_file, capsys):
    assert cli.main(["play", str(policy_file), "-o", str(tmp_path / "x.mp4")]) == 2
    err = capsys.readouterr().err
    assert "imageio-ffmpeg" in err and "write a .gif instead" in err and not (tmp_path / "x.mp4").exists()


@needs_gl
def test_stills_mark_forward_and_show_the_terrain_features():
    from robonet.envs.camera import FrameRenderer
    from robonet.envs.render import _posed, render_array

    flat = render_array(ant_v5_design(), "flat", 240, 180)
    stairs = render_array(ant_v5_design(), "stairs", 240, 180)
    model, data = _posed(ant_v5_design(), "flat")
    with FrameRenderer(model, (1, 0, 0), 240, 180, track=False, ahead=1.0, arrow=False) as frames:
        bare = frames(data)
    assert _share_near(flat, ARROW_RGBA) > 0.001 > _share_near(bare, ARROW_RGBA) * 10   # the forward arrow
    assert _share_near(stairs, FEATURE_RGBA) > 0.05 > _share_near(flat, FEATURE_RGBA)   # the steps, in their colour
