"""The annotated frame of ``tactinsert track``: its arrows against OpenCV's own arrowedLine,
and the banner's colour and text by state."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np

from tactinsert.tactile import annotation


def _result(rng, m: int, contact: bool, slip: bool):
    return SimpleNamespace(
        displacement=rng.normal(0, 2, (1, m, 2)).astype(np.float32),
        tracked=rng.random((1, m)) < 0.8,
        contact=np.array([contact]),
        slip=np.array([slip]),
    )


def test_arrows_are_those_of_cv2_arrowed_line():
    """Below the banner, the drawn arrows are cv2.arrowedLine's (tipLength 0.3, anti-aliased)
    pixel for pixel but for rounding of a barb's end: at most 0.1 % of the pixels differ."""
    rng = np.random.default_rng(3)
    m = 200
    ref = SimpleNamespace(positions=(rng.random((m, 2)) * [600, 420] + [20, 40]).astype("f4"))
    res = _result(rng, m, contact=True, slip=False)
    frame = np.full((480, 640, 3), 128, np.uint8)
    got = annotation.annotate(frame, ref, res, 0, 3.0)
    want = frame.copy()
    for i in range(m):
        a = np.rint(ref.positions[i]).astype(int)
        b = np.rint(ref.positions[i] + 3.0 * res.displacement[0, i]).astype(int)
        color = annotation.TRACKED_BGR if res.tracked[0, i] else annotation.LOST_BGR
        cv2.arrowedLine(want, tuple(a), tuple(b), color, 1, cv2.LINE_AA, tipLength=0.3)
    body = (slice(20, -3), slice(3, -3))  # below the banner, inside the border
    differ = np.abs(got[body].astype(int) - want[body].astype(int)).max(-1) > 0
    assert differ.mean() < 1e-3
    assert frame.max() == 128  # the input is left as it was


def test_banner_colour_and_text_follow_the_state():
    rng = np.random.default_rng(4)
    ref = SimpleNamespace(positions=np.array([[100.0, 100.0]], np.float32))
    frame = np.zeros((120, 160, 3), np.uint8)
    for contact, slip, state in (
        (False, False, ""),
        (True, False, "contact"),
        (True, True, "SLIP"),
    ):
        res = _result(rng, 1, contact, slip)
        assert annotation.state_of(res, 0) == state
        img = annotation.annotate(frame, ref, res, 0, 3.0, label=7)
        assert tuple(img[2, 150]) == annotation.STATE_BGR[state]  # banner, right of the text
        assert tuple(img[60, 0]) == annotation.STATE_BGR[state]  # border


def test_odd_sizes_are_padded_to_even(tmp_path):
    """A 427 x 321 recording gives a 428 x 322 video that decodes to every frame."""
    assert annotation.video_size(427, 321) == (428, 322)
    video = annotation.AnnotatedVideo(tmp_path / "a.mp4", 10.0)
    for k in range(5):
        video.write(np.full((321, 427, 3), 40 * k, np.uint8))
    video.close()
    cap = cv2.VideoCapture(str(tmp_path / "a.mp4"))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    assert len(frames) == 5 and all(f.shape == (322, 428, 3) for f in frames)
    assert [round(float(f[:321, :427].mean()) / 40) for f in frames] == [0, 1, 2, 3, 4]
    assert not list(tmp_path.glob(".a.*"))  # the temporary file was renamed


def test_aborted_video_leaves_nothing(tmp_path):
    video = annotation.AnnotatedVideo(tmp_path / "a.mp4", 10.0)
    video.write(np.zeros((48, 64, 3), np.uint8))
    video.abort()
    assert list(tmp_path.iterdir()) == []
