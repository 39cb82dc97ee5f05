"""planrl render's defaults: a suite route is recorded to its end, a town for 30 s."""

from __future__ import annotations

import cv2
import pytest

from services import render as command


def frames(path) -> tuple[int, int, int]:
    """(frame count, width, height) of an MP4."""
    video = cv2.VideoCapture(str(path))
    try:
        return (int(video.get(cv2.CAP_PROP_FRAME_COUNT)), int(video.get(cv2.CAP_PROP_FRAME_WIDTH)),
                int(video.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    finally:
        video.release()


@pytest.mark.slow
def test_a_suite_route_is_recorded_to_its_end(tmp_path, capsys):
    out = tmp_path / "route.mp4"
    # smoke_2 takes the scripted expert 349 steps: past the 300 a town gets
    assert command.main(["--suite", "procedural_smoke", "--route", "2", "--scale", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.endswith("ended by completed\n"), printed
    steps = int(printed.split(": ")[1].split(" steps")[0])
    assert steps > command.TOWN_STEPS and frames(out)[0] == steps + 1


def test_a_town_episode_is_cut_at_the_default_and_bad_counts_are_refused(tmp_path, capsys):
    out = tmp_path / "town.mp4"
    assert command.main(["--steps", "0", "--out", str(out)]) == 2
    assert "--steps must be a positive integer" in capsys.readouterr().err
    assert command.TOWN_STEPS == 300
    assert command.main(["--steps", "4", "--vehicles", "0", "--pedestrians", "0", "--out", str(out)]) == 0
    count, width, height = frames(out)
    assert count == 5 and width == command.PICTURE_PX and height > width  # the caption band on top
