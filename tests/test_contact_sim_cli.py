"""``tactinsert render``: files written, ground truth consistent with the frame."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from tactinsert import cli


def test_render_writes_frame_truth_and_sheet(tmp_path: Path) -> None:
    out = tmp_path / "r"
    # The cylinder lying along pad -y (roll 90 deg), its axis 16.5 mm above the gel: 1 mm press.
    rc = cli.main(
        [
            "render",
            "--object",
            "cylinder",
            "--pose=0,60,16.5,90,0,0",
            "--grasp-pose=0.2,60,16.5,90,0,0",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    for name in ("frame.png", "reference.png", "truth.npz", "truth.json", "contact_sheet.png"):
        assert (out / name).is_file(), name
    frame = cv2.imread(str(out / "frame.png"))
    assert frame.shape == (480, 640, 3)
    truth = json.loads((out / "truth.json").read_text())
    assert truth["contact"] and truth["max_depth_m"] == pytest.approx(0.001, abs=2e-6)
    half = np.sqrt(2 * 0.0175 * 0.001 - 1e-6)
    assert truth["contact_area_m2"] == pytest.approx(2 * half * 0.01875, rel=0.05)
    z = np.load(out / "truth.npz")
    assert z["markers"].shape == z["reference_markers"].shape == (300, 2)
    assert z["depth"].shape == (120, 160) and z["contact_mask"].dtype == bool
    assert z["shear"].shape == (30, 40, 2)
    # The object moved -0.2 mm in x since the grasp: stuck markers moved by -0.2 mm in pixels,
    # plus the dilation, which is antisymmetric about the strip's axis (x = 0) and averages out.
    u = z["markers"] - z["reference_markers"]
    inside = np.abs(z["reference_markers"][:, 0] - 319.5) * (0.025 / 640) < half - 0.0008
    assert inside.sum() >= 60
    assert u[inside, 0].mean() == pytest.approx(-0.0002 / (0.025 / 640), abs=0.05)
    assert abs(u[inside, 1].mean()) < 0.05
    assert sheet_ok(out / "contact_sheet.png")


def sheet_ok(path: Path) -> bool:
    img = cv2.imread(str(path))
    return img is not None and img.shape == (960, 1280, 3)


def test_render_default_pose_and_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        cli.main(
            [
                "render",
                "--object",
                "charger",
                "--press",
                "0.5",
                "--shift",
                "0.1",
                "0",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    assert "charger: contact area" in capsys.readouterr().out
    assert cli.main(["render", "--object", "teapot", "--out", str(tmp_path)]) == 1
    assert "valid names" in capsys.readouterr().err
    assert cli.main(["render", "--pose=1,2,3", "--out", str(tmp_path)]) == 2
    assert "--pose" in capsys.readouterr().err


def test_sheet_of_rendered_and_real_frames(tmp_path: Path, real_data_dir: Path) -> None:
    assert (
        cli.main(["render", "--sheet", "--real-dir", str(real_data_dir), "--out", str(tmp_path)])
        == 0
    )
    img = cv2.imread(str(tmp_path / "rendered_vs_real.png"))
    assert img.shape == (640, 1280, 3)
    # Real (top) and rendered (bottom) rows have similar overall colour statistics.
    top, bottom = img[:320].reshape(-1, 3).mean(0), img[320:].reshape(-1, 3).mean(0)
    assert np.abs(top - bottom).max() < 40
