"""``tactinsert track`` on a folder made from the real GelSlim 3.0 frames and on a video."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest

from tactinsert.cli import main


def _rows(path: Path) -> list[list[str]]:
    with open(path, newline="") as f:
        return list(csv.reader(f))


@pytest.fixture()
def real_folder(real_data_dir: Path, tmp_path: Path) -> Path:
    src = real_data_dir / "gelslim3"
    folder = tmp_path / "recording"
    folder.mkdir()
    # Names sort as ref, then the three ball presses.
    for k, name in enumerate(["ref.jpg", "sample_10.jpg", "sample_20.jpg", "sample_29.jpg"]):
        shutil.copy(src / name, folder / f"{k:02d}_{name}")
    return folder


def test_track_folder_of_real_frames(real_folder: Path, tmp_path: Path):
    out = tmp_path / "out"
    assert main(["track", str(real_folder), "--out", str(out), "--no-progress"]) == 0
    markers = _rows(out / "markers.csv")
    assert markers[0] == ["frame", "marker", "row", "col", "x0", "y0", "x", "y", "tracked"]
    body = markers[1:]
    frames = {int(r[0]) for r in body}
    assert frames == {0, 1, 2, 3}
    n = sum(1 for r in body if r[0] == "0")
    assert len(body) == 4 * n and 239 <= n <= 265
    # Frame 0 is the reference: every marker sits at its reference position.
    for r in body[:n]:
        assert r[4] == r[6] and r[5] == r[7] and r[8] == "1"
    slip = _rows(out / "slip.csv")
    assert slip[0] == ["frame", "contact", "slip", "deviating", "rotation_deg"]
    assert [r[0] for r in slip[1:]] == ["0", "1", "2", "3"]
    assert slip[1][1] == "0"  # no contact in the reference
    assert all(r[1] == "1" for r in slip[2:])  # the ball presses are contact
    assert (out / "displacement.png").stat().st_size > 1000
    assert sorted(p.name for p in (out / "annotated").iterdir()) == [
        f"frame_{k:05d}.png" for k in range(4)
    ]


def test_track_video_with_reference_index(real_data_dir: Path, tmp_path: Path):
    import cv2

    src = real_data_dir / "gelslim3"
    imgs = [cv2.imread(str(src / n)) for n in ["sample_10.jpg", "ref.jpg", "ref.jpg"]]
    video = tmp_path / "clip.avi"
    h, w = imgs[0].shape[:2]
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (w, h))
    if not writer.isOpened():
        pytest.skip("OpenCV cannot write MJPG video here")
    for im in imgs:
        writer.write(im)
    writer.release()
    out = tmp_path / "out"
    code = main(["track", str(video), "--out", str(out), "--reference", "1", "--no-images"])
    assert code == 0
    slip = _rows(out / "slip.csv")
    contact = [r[1] for r in slip[1:]]
    assert contact == ["1", "0", "0"]  # the press before the reference frame is contact
    assert not (out / "annotated").exists()


def test_track_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    assert main(["track", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 1
    assert "does not exist" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["track", str(empty), "--out", str(tmp_path / "o")]) == 1
    assert "no images" in capsys.readouterr().err
    blank = tmp_path / "blank"
    blank.mkdir()
    import cv2

    cv2.imwrite(str(blank / "a.png"), np.full((120, 160, 3), 200, np.uint8))
    assert main(["track", str(blank), "--out", str(tmp_path / "o")]) == 1
    assert "no markers" in capsys.readouterr().err
