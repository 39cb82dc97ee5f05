"""The RGB picture shows each layer in its colour; videos come back with every frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from PIL import Image

from common.sim.bev import BevConfig, BevMap, render_bev, route_ahead, world_to_pixels
from common.sim.render import EGO, PEDESTRIAN, ROAD, ROUTE, TRAJECTORY, VEHICLE, VideoWriter, render_rgb
from tests.sim.staged import boxes, ego_state, light, snapshot, straight_road, straight_route

CONFIG = BevConfig()


@pytest.fixture(scope="module")
def scene_bev() -> np.ndarray:
    route = straight_route()
    history = [snapshot(ego_state(x=0.0, y=-1.75), vehicles=boxes((10.0 + 0.5 * k, -1.75, 0.0, 4.0, 2.0)),
                        pedestrians=boxes((6.0, 4.5, 0.0, 0.5, 0.5), on_road=False),
                        signals=(light(25.0, "red", y=-1.75),)) for k in range(16)]
    line = route_ahead(route.points - [0, 1.75], route.arc_length, 200.0, 80.0)
    return render_bev(BevMap(straight_road(), CONFIG), history, line)


def test_layers_take_the_papers_colours(scene_bev):
    image = render_rgb(scene_bev, CONFIG, scale=1)
    assert image.shape == (192, 192, 3) and image.dtype == np.uint8
    assert tuple(image[152, 96]) == EGO
    assert tuple(image[152 - 5 * 17, 96]) == VEHICLE  # newest slice: 17.5 m ahead
    assert tuple(image[152 - 30, 96 - 30]) == PEDESTRIAN  # pedestrian 6 m ahead, 6 m left
    assert tuple(image[152 - 125, 96]) == (255, 0, 0)  # red stop line 25 m ahead
    assert tuple(image[60, 96 - 15]) == ROAD  # the other lane, off the route
    assert tuple(image[40, 96 + 4]) == ROUTE  # 22 m ahead, past the vehicle, inside the 3.2 m route line


def test_vehicle_history_fades(scene_bev):
    image = render_rgb(scene_bev, CONFIG, scale=1).astype(int)
    # 8.4 m ahead only the -1.5 s slice (then 10 m ahead) covers the route: a quarter blue over grey
    oldest = image[152 - 42, 96]
    np.testing.assert_allclose(oldest, 0.75 * np.array(ROUTE) + 0.25 * np.array(VEHICLE), atol=1)


def test_trajectory_is_drawn_green_and_scale_enlarges(scene_bev):
    trajectory = np.stack([np.linspace(0, 8, 11), np.full(11, -1.75)], axis=1)
    pixels = world_to_pixels(trajectory, 0.0, -1.75, 0.0, CONFIG)
    image = render_rgb(scene_bev, CONFIG, trajectory_pixels=pixels, scale=2)
    assert image.shape == (384, 384, 3)
    assert tuple(image[2 * (152 - 30), 2 * 96]) == TRAJECTORY


def test_captions_sit_in_a_band_above_the_picture_and_hide_none_of_it(scene_bev):
    plain = render_rgb(scene_bev, CONFIG, scale=2)
    captioned = render_rgb(scene_bev, CONFIG, scale=2, captions=("grid_small", "t  12.3 s  v  4.5 m/s"))
    band = captioned.shape[0] - plain.shape[0]
    assert band > 0 and band % 2 == 0 and captioned.shape[1:] == plain.shape[1:]
    np.testing.assert_array_equal(captioned[band:], plain)  # the stop lines at the top stay visible
    assert captioned[:band].any()


def test_rejects_wrong_shapes():
    with pytest.raises(ValueError, match="BEV"):
        render_rgb(np.zeros((3, 192, 192), np.uint8))


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_video_writer_keeps_every_frame(tmp_path, scene_bev, suffix):
    path = tmp_path / f"episode{suffix}"
    frame = render_rgb(scene_bev, CONFIG, scale=1)
    with VideoWriter(path, fps=10) as video:
        for k in range(5):
            video.write(np.roll(frame, k, axis=0))
    assert video.frames_written == 5 and path.stat().st_size > 0
    if suffix == ".mp4":
        capture = cv2.VideoCapture(str(path))
        count = 0
        while capture.read()[0]:
            count += 1
        capture.release()
        assert count == 5
    else:
        with Image.open(path) as gif:
            assert gif.n_frames == 5 and gif.size == (192, 192)


def test_video_writer_refuses_mixed_sizes_and_unknown_suffixes(tmp_path):
    with pytest.raises(ValueError, match=".mp4 or .gif"):
        VideoWriter(tmp_path / "x.avi")
    video = VideoWriter(tmp_path / "x.gif")
    video.write(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="differs"):
        video.write(np.zeros((12, 10, 3), np.uint8))


def test_planrl_render_records_an_episode(tmp_path, capsys):
    from services import render as command

    out = tmp_path / "episode.gif"
    assert command.main(["--steps", "5", "--vehicles", "0", "--pedestrians", "0", "--out", str(out)]) == 0
    with Image.open(out) as gif:
        assert gif.n_frames == 6 and gif.size[0] == 576 > gif.size[1] - 576 > 0  # reset and five steps; captions
    assert "5 steps" in capsys.readouterr().out
    assert command.main(["--out", str(tmp_path / "x.avi")]) == 2


@pytest.mark.parametrize("preset", ["paper", "compact"])
def test_planrl_render_drives_a_checkpoint_on_the_bev_it_was_trained_on(tmp_path, preset):
    import gymnasium as gym

    from common.policy import Policy
    from common.ppo.checkpoint import save_checkpoint
    from common.ppo.update import Learner
    from common.presets import get_preset
    import common.sim  # noqa: F401  (registers PlanRL/Town-v0)
    from services import render as command

    chosen = get_preset(preset)
    settings = chosen.env_settings("PlanRL/Town-v0")
    env = gym.make("PlanRL/Town-v0", **settings)
    spaces = env.observation_space, env.action_space
    env.close()
    learner = Learner(Policy.build(chosen.policy, *spaces), chosen.ppo, "cpu", seed=0)
    checkpoint = save_checkpoint(tmp_path / "checkpoints", learner, preset=preset, env=settings)
    out = tmp_path / "expert.gif"
    argv = ["--policy", "checkpoint", "--checkpoint", str(checkpoint), "--steps", "3", "--out", str(out)]
    assert command.main(argv + ["--vehicles", "0", "--pedestrians", "0"]) == 0
    with Image.open(out) as gif:
        assert gif.n_frames == 4 and gif.size[0] == 576  # 192 px x 3, 96 px x 6: big enough to read
    direct = tmp_path / "direct.gif"  # the checkpoint file as --policy, as planrl evaluate takes it
    argv = ["--policy", str(checkpoint), "--steps", "3", "--out", str(direct), "--vehicles", "0", "--pedestrians", "0"]
    assert command.main(argv) == 0
    with Image.open(direct) as gif:
        assert gif.n_frames == 4 and gif.size[0] == 576  # 192 px x 3, 96 px x 6: big enough to read


def test_planrl_render_samples_a_checkpoint_reproducibly_when_asked(tmp_path, capsys):
    import gymnasium as gym

    from common.policy import Policy
    from common.ppo.checkpoint import save_checkpoint
    from common.ppo.update import Learner
    from common.presets import get_preset
    import common.sim  # noqa: F401  (registers PlanRL/Town-v0)
    from services import render as command

    chosen = get_preset("compact")
    settings = chosen.env_settings("PlanRL/Town-v0")
    env = gym.make("PlanRL/Town-v0", **settings)
    spaces = env.observation_space, env.action_space
    env.close()
    checkpoint = save_checkpoint(tmp_path, Learner(Policy.build(chosen.policy, *spaces), chosen.ppo, "cpu", seed=0),
                                 preset="compact", env=settings)
    printed = []
    for extra in ([], ["--sample"], ["--sample"]):
        argv = ["--policy", str(checkpoint), "--steps", "30", "--out", str(tmp_path / "x.gif"), *extra]
        assert command.main(argv + ["--vehicles", "0", "--pedestrians", "0"]) == 0
        printed.append(capsys.readouterr().out.split("return ")[1].split(",")[0])
    mode, sampled, again = printed
    assert sampled == again != mode


def test_planrl_render_honours_scale_and_drives_a_suite_route(tmp_path, capsys):
    from services import render as command

    out = tmp_path / "route.gif"
    argv = ["--suite", "procedural_smoke", "--route", "1", "--steps", "2", "--scale", "1", "--out", str(out)]
    assert command.main(argv) == 0
    with Image.open(out) as gif:
        assert gif.n_frames == 3 and gif.size[0] == 192
    assert "2 steps" in capsys.readouterr().out
    assert command.main(["--suite", "procedural_smoke", "--route", "9", "--out", str(out)]) == 2
    assert "outside suite" in capsys.readouterr().err


def test_planrl_render_reports_a_garbage_checkpoint_without_a_traceback(tmp_path, capsys):
    from services import render as command

    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x80\x02 not a checkpoint")
    for argv in (["--policy", str(garbage)], ["--policy", "checkpoint", "--checkpoint", str(garbage)]):
        assert command.main([*argv, "--out", str(tmp_path / "x.gif")]) == 2
        err = capsys.readouterr().err
        assert "cannot read checkpoint" in err and "Traceback" not in err


def test_planrl_render_reports_a_bad_town_without_a_traceback(tmp_path, capsys):
    from services import render as command

    assert command.main(["--town", "nowhere", "--out", str(tmp_path / "x.gif")]) == 2
    assert "unknown town 'nowhere'" in capsys.readouterr().err
