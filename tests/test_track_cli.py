"""``tactinsert track`` on a folder made from the real GelSlim 3.0 frames, on videos and on
.npy arrays: its CSVs, the annotated video or PNGs, and its flags."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tactinsert.cli import main


def _rows(path: Path) -> list[list[str]]:
    with open(path, newline="") as f:
        return list(csv.reader(f))


def _mjpg_writer(path: Path, size: tuple[int, int]):
    """An MJPG AVI writer at 10 fps. OpenCV writes MJPG AVI with its own built-in encoder (no
    FFmpeg or system codec involved), so a writer that does not open is a broken install."""
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, size)
    assert writer.isOpened(), f"OpenCV {cv2.__version__} could not open an MJPG writer"
    return writer


def _marker_rows(reference, result) -> list[list[str]]:
    """The rows markers.csv documents (frame, marker, row, col, x0, y0, x, y, tracked; px to
    3 decimals), written out here from a tracking result."""
    rows = []
    for k in range(len(result)):
        for i, (x0, y0) in enumerate(reference.positions):
            x, y = result.positions[k][i]
            row, col = int(reference.row[i]), int(reference.col[i])
            tracked = str(int(bool(result.tracked[k][i])))
            rows.append(
                [str(k), str(i), str(row), str(col), f"{x0:.3f}", f"{y0:.3f}", f"{x:.3f}"]
                + [f"{y:.3f}", tracked]
            )
    return rows


def _slip_rows(result) -> list[list[str]]:
    """The rows slip.csv documents (frame, contact, slip, deviating, rotation_deg to 4 decimals)."""
    return [
        [str(k), str(int(bool(result.contact[k]))), str(int(bool(result.slip[k])))]
        + [str(int(result.deviating[k])), f"{float(result.rotation_deg[k]):.4f}"]
        for k in range(len(result))
    ]


def _check_known_motion(markers: list[list[str]], moves: list[np.ndarray], p0: np.ndarray):
    """The tracked markers of markers.csv moved as the synthetic pad was moved: ``moves[k]`` is
    the displacement (M, 2) px of the lattice points ``p0`` in frame k. Each marker is matched to
    its lattice point by its reference position; the tracker's sub-pixel accuracy on these
    frames is 0.1 px on average and 0.5 px at worst (tests/test_marker_track.py)."""
    ref = np.array([[float(r[4]), float(r[5])] for r in markers if r[0] == markers[0][0]])
    nearest = np.argmin(((ref[:, None, :] - p0[None, :, :]) ** 2).sum(-1), axis=1)
    assert np.abs(ref - p0[nearest]).max() < 0.5  # every marker found at its lattice point
    err = []
    for r in markers:
        if r[8] == "1":
            k, i = int(r[0]), int(r[1])
            moved = np.array([float(r[6]) - float(r[4]), float(r[7]) - float(r[5])])
            err.append(np.hypot(*(moved - moves[k][nearest[i]])))
    err = np.asarray(err)
    assert len(err) > 0.9 * len(markers)  # nearly all markers stay tracked
    assert err.mean() <= 0.1 and err.max() <= 0.5, (err.mean(), err.max())


@pytest.fixture()
def real_folder(real_data_dir: Path, tmp_path: Path) -> Path:
    src = real_data_dir / "gelslim3"
    folder = tmp_path / "recording"
    folder.mkdir()
    # Names sort as ref, then the three ball presses.
    for k, name in enumerate(["ref.jpg", "sample_10.jpg", "sample_20.jpg", "sample_29.jpg"]):
        shutil.copy(src / name, folder / f"{k:02d}_{name}")
    return folder


def _decode(path: Path) -> list[np.ndarray]:
    import cv2

    cap = cv2.VideoCapture(str(path))
    assert cap.isOpened(), f"OpenCV cannot open {path}"
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    return frames


def test_track_folder_of_real_frames(real_folder: Path, tmp_path: Path):
    from tactinsert.tactile.annotation import STATE_BGR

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
    # The grid the reference shows: every marker of frame 0, and 18 columns of whole markers
    # plus a cut one across the 427 px frame, so a spacing near 427 / 19.5 = 21.9 px.
    grid = json.loads((out / "grid_estimate.json").read_text())
    assert grid["n_markers"] == n and grid["image_size"] == [427, 320]
    assert abs(grid["spacing"] - 427 / 19.5) < 0.1 * 427 / 19.5, grid["spacing"]
    # The default annotated output: an MP4 that decodes to every frame, at the frames' size
    # rounded up to even (427 x 320 -> 428 x 320), its banner in the state's colour.
    assert not (out / "annotated").exists()
    video = _decode(out / "annotated.mp4")
    assert len(video) == 4
    assert all(v.shape == (320, 428, 3) for v in video)
    for k, img in enumerate(video):
        state = "SLIP" if slip[1 + k][2] == "1" else ("contact" if slip[1 + k][1] == "1" else "")
        # a banner pixel away from the text; lossy coding moves a colour by a few levels
        got = img[2, 420].astype(int)
        assert np.abs(got - np.array(STATE_BGR[state])).max() < 40, (k, state, got)


def test_annotated_png_and_both(real_folder: Path, tmp_path: Path):
    """--annotated png writes the PNG sequence (at the frames' own size) and no video;
    --annotated both writes both; the PNGs equal the video's frames up to its lossy coding."""
    import cv2

    out = tmp_path / "png"
    args = ["track", str(real_folder), "--no-progress", "--annotated"]
    assert main([*args, "png", "--out", str(out)]) == 0
    names = sorted(p.name for p in (out / "annotated").iterdir())
    assert names == [f"frame_{k:05d}.png" for k in range(4)]
    assert not (out / "annotated.mp4").exists()
    pngs = [cv2.imread(str(out / "annotated" / n)) for n in names]
    assert all(p.shape == (320, 427, 3) for p in pngs)
    both = tmp_path / "both"
    assert main([*args, "both", "--out", str(both)]) == 0
    video = _decode(both / "annotated.mp4")
    assert len(video) == 4 and len(list((both / "annotated").iterdir())) == 4
    for png, v in zip(pngs, video, strict=True):
        diff = np.abs(png.astype(int) - v[:, :427].astype(int))
        assert diff.mean() < 8  # mp4v at OpenCV's default quality: a few grey levels


def test_annotated_flags_conflict(real_folder: Path, tmp_path: Path, capsys):
    args = ["track", str(real_folder), "--out", str(tmp_path / "o"), "--no-progress"]
    assert main([*args, "--no-images", "--annotated", "mp4"]) == 2
    assert "--no-images means --annotated none" in capsys.readouterr().err
    assert main([*args, "--no-images", "--annotated", "none"]) == 0
    assert main([*args, "--fps", "0"]) == 2


def test_track_video_with_reference_index(real_data_dir: Path, tmp_path: Path):
    import cv2

    src = real_data_dir / "gelslim3"
    imgs = [cv2.imread(str(src / n)) for n in ["sample_10.jpg", "ref.jpg", "ref.jpg"]]
    video = tmp_path / "clip.avi"
    h, w = imgs[0].shape[:2]
    writer = _mjpg_writer(video, (w, h))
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


def _synthetic_folder(
    folder: Path, n: int
) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """``n`` lossless PNG frames of a synthetic pad pressed and dragged (part of it slipping),
    frame 0 at rest; returns the RGB frames, each frame's displacement (M, 2) px of the lattice
    points, and the lattice points (M, 2) px."""
    import cv2

    from tactinsert import _native

    p0 = np.asarray(_native.synth_lattice())
    folder.mkdir()
    frames, moves = [], []
    for k in range(n):
        t = k / (n - 1)
        move = np.zeros_like(p0)
        move[:, 0] = np.where(p0[:, 0] > 420, 9.0, 2.5) * t  # the right part slips
        move[:, 1] = -1.5 * t
        rgb = _native.synth_frame(p0 + move, seed=70 + k)
        cv2.imwrite(str(folder / f"f{k:03d}.png"), rgb[:, :, ::-1])
        frames.append(rgb)
        moves.append(move)
    return frames, moves, p0


def test_long_input_streams_in_chunks_like_one_shot(tmp_path: Path, monkeypatch):
    from tactinsert.tactile import frames as frame_io
    from tactinsert.tactile import tracking

    n, chunk = 23, 5
    frames, moves, p0 = _synthetic_folder(tmp_path / "long", n)
    # Spy: chunk sizes tracked, and how many images had been read when each chunk was
    # tracked (streaming: at most the reference and one chunk ahead of the results).
    reads = {"n": 0}
    seen: list[tuple[int, int]] = []
    read_image = frame_io.read_image
    read_image_bgr = frame_io.read_image_bgr

    def counting_read(path):
        reads["n"] += 1
        return read_image(path)

    def counting_read_bgr(path):
        reads["n"] += 1
        return read_image_bgr(path)

    track_chunk = tracking.TrackStream.track

    def spy(self, fr):
        seen.append((len(fr), reads["n"]))
        return track_chunk(self, fr)

    monkeypatch.setattr(frame_io, "read_image", counting_read)
    monkeypatch.setattr(frame_io, "read_image_bgr", counting_read_bgr)
    monkeypatch.setattr(tracking.TrackStream, "track", spy)
    out = tmp_path / "out"
    args = ["track", str(tmp_path / "long"), "--out", str(out), "--chunk", str(chunk)]
    assert main([*args, "--no-progress", "--annotated", "png"]) == 0
    assert [s for s, _ in seen] == [5, 5, 5, 5, 3]
    for i, (_, r) in enumerate(seen):
        assert r <= 1 + (i + 1) * chunk  # the reference, then chunk by chunk
    markers = _rows(out / "markers.csv")
    slip = _rows(out / "slip.csv")
    assert markers[0] == ["frame", "marker", "row", "col", "x0", "y0", "x", "y", "tracked"]
    assert slip[0] == ["frame", "contact", "slip", "deviating", "rotation_deg"]
    _check_known_motion(markers[1:], moves, p0)
    # One-shot tracking of all frames (the same kernel as the chunks) gives the same rows,
    # value for value.
    tracker = tracking.MarkerTracker.from_reference(frames[0])
    whole = tracker.track(np.stack(frames))
    assert whole.slip.any() and not whole.slip[0]  # the drag makes slip
    assert markers[1:] == _marker_rows(tracker.reference, whole)
    assert slip[1:] == _slip_rows(whole)
    assert len(slip) == n + 1 and slip[-1][0] == str(n - 1)
    names = sorted(p.name for p in (out / "annotated").iterdir())
    assert names == [f"frame_{k:05d}.png" for k in range(n)]
    assert (out / "displacement.png").stat().st_size > 1000


def test_video_streams_in_chunks_like_one_shot(tmp_path: Path):
    """A video tracked one frame at a time (``--chunk 1``, reference = the last frame, counted
    from the end) gives the rows of one-shot tracking of its decoded frames."""

    from tactinsert.tactile.frames import FrameSource
    from tactinsert.tactile.tracking import MarkerTracker

    frames, _, _ = _synthetic_folder(tmp_path / "src", 6)
    video = tmp_path / "clip.avi"
    writer = _mjpg_writer(video, (640, 480))
    for f in frames:
        writer.write(np.ascontiguousarray(f[:, :, ::-1]))
    writer.release()
    source = FrameSource(video)
    decoded = list(source)
    assert len(decoded) == 6 and source.total in (None, 6)
    out = tmp_path / "out"
    args = ["track", str(video), "--out", str(out), "--reference", "-1", "--chunk", "1"]
    assert main([*args, "--no-images", "--no-progress"]) == 0
    tracker = MarkerTracker.from_reference(decoded[-1])
    whole = tracker.track(np.stack(decoded))
    assert _rows(out / "markers.csv")[1:] == _marker_rows(tracker.reference, whole)
    assert _rows(out / "slip.csv")[1:] == _slip_rows(whole)
    assert main([*args[:-2], "--chunk", "0"]) == 2


def test_npy_input_gives_the_rows_of_its_frames(tmp_path: Path):
    """A .npy array of frames (RGB, and the same frames gray) is tracked like the folder of
    the same frames: the same rows, value for value (gray = 3 x the mean of r, g, b is the
    tracker's intensity when r = g = b)."""
    frames, moves, p0 = _synthetic_folder(tmp_path / "src", 8)
    arr = np.stack(frames)
    np.save(tmp_path / "rec.npy", arr)
    out_f, out_n = tmp_path / "folder", tmp_path / "npy"
    assert main(["track", str(tmp_path / "src"), "--out", str(out_f), "--no-images"]) == 0
    assert main(["track", str(tmp_path / "rec.npy"), "--out", str(out_n), "--chunk", "3"]) == 0
    assert _rows(out_n / "markers.csv") == _rows(out_f / "markers.csv")
    assert _rows(out_n / "slip.csv") == _rows(out_f / "slip.csv")
    _check_known_motion(_rows(out_n / "markers.csv")[1:], moves, p0)
    assert len(_decode(out_n / "annotated.mp4")) == 8
    gray = np.repeat(arr[..., :1], 3, axis=-1)  # r = g = b: the gray frame's intensity is 3 x it
    np.save(tmp_path / "gray3.npy", gray)
    np.save(tmp_path / "gray.npy", np.ascontiguousarray(gray[..., 0]))
    out_g3, out_g = tmp_path / "g3", tmp_path / "g"
    assert main(["track", str(tmp_path / "gray3.npy"), "--out", str(out_g3), "--no-images"]) == 0
    assert main(["track", str(tmp_path / "gray.npy"), "--out", str(out_g)]) == 0
    assert _rows(out_g / "markers.csv") == _rows(out_g3 / "markers.csv")
    assert len(_decode(out_g / "annotated.mp4")) == 8


def test_npy_input_errors(tmp_path: Path, capsys):
    np.save(tmp_path / "f.npy", np.zeros((2, 10, 10, 3), np.float32))
    assert main(["track", str(tmp_path / "f.npy"), "--out", str(tmp_path / "o")]) == 1
    assert "expected frames (F, H, W, 3) or (F, H, W) uint8" in capsys.readouterr().err
    (tmp_path / "bad.npy").write_bytes(b"not numpy")
    assert main(["track", str(tmp_path / "bad.npy"), "--out", str(tmp_path / "o")]) == 1
    assert "not a readable .npy array" in capsys.readouterr().err


def test_tracking_is_the_same_in_bgr_and_rgb(real_data_dir: Path):
    """The command hands the tracker frames in the order OpenCV decodes them (BGR): the
    tracker's intensity is r + g + b, so both orders give the same results bit for bit."""
    import cv2

    from tactinsert.tactile.tracking import MarkerTracker

    src = real_data_dir / "gelslim3"
    bgr = [cv2.imread(str(src / n)) for n in ("ref.jpg", "sample_10.jpg", "sample_29.jpg")]
    rgb = [np.ascontiguousarray(b[:, :, ::-1]) for b in bgr]
    t_rgb = MarkerTracker.from_reference(rgb[0])
    t_bgr = MarkerTracker.from_reference(bgr[0])
    np.testing.assert_array_equal(t_rgb.reference.positions, t_bgr.reference.positions)
    a, b = t_rgb.track(np.stack(rgb)), t_bgr.track(np.stack(bgr))
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.tracked, b.tracked)
