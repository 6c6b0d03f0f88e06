"""Exposure and lighting differences between a recording and its reference frame: normalised
where a gain undoes them, refused with a message naming the problem where it cannot; on the
real GelSlim 3.0 frames (strong uneven RGB lighting and vignetting) with synthetic exposure
changes, and on synthetic frames with known marker positions."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from tactinsert.cli import main
from tactinsert.tactile.lighting import IlluminationCheck, LightingError

SPACING = 21.6
"""Marker spacing of the real GelSlim 3.0 frames (px; what the tracker measures on ref.jpg)."""


def _read(path: Path) -> np.ndarray:
    import cv2

    return np.ascontiguousarray(cv2.imread(str(path))[:, :, ::-1])


def _gain(frame: np.ndarray, g: float) -> np.ndarray:
    """The frame a camera would give at ``g`` times the exposure (linear, clipped at 255)."""
    return np.clip(np.rint(frame.astype(np.float64) * g), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def gelslim3(real_data_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    src = real_data_dir / "gelslim3"
    ref = _read(src / "ref.jpg")
    frames = np.stack([ref] + [_read(src / f"sample_{i}.jpg") for i in (10, 20, 29)])
    return ref, frames


@pytest.mark.parametrize("g", [0.55, 0.8, 1.06])
def test_exposure_change_is_normalised(gelslim3, g: float):
    """Frames at another exposure than the reference track like the frames at its exposure
    once normalised: a no-contact copy of the reference stays without contact, and every
    marker lands within 0.25 px of where it is tracked at the reference's exposure (the
    gain's rounding to 8 bits moves edges by a fraction of a grey level; measured at most
    0.19 px). Untouched, the same frames show spurious displacement. The markers compared are
    those wholly in view: the border's cut markers, fitted to half a dot, are measured in
    docs/results.md ("Known limits")."""
    from tactinsert.tactile.tracking import MarkerTracker

    ref, frames = gelslim3
    tracker = MarkerTracker.from_reference(ref)
    truth = tracker.track(frames)
    shifted = np.stack([_gain(f, g) for f in frames])
    check = IlluminationCheck(ref, SPACING)
    fixed = check(shifted)
    assert check.normalised == len(frames)
    res = tracker.track(fixed)
    assert not res.contact[0] and res.contact[1:].all()
    both = truth.tracked & res.tracked
    assert both.sum() >= 0.99 * truth.tracked.sum()
    whole = both & ~truth.truncated & ~res.truncated
    err = np.linalg.norm(res.positions - truth.positions, axis=-1)[whole]
    assert err.max() < 0.25, err.max()
    raw = tracker.track(shifted)
    raw_err = np.linalg.norm(raw.positions - truth.positions, axis=-1)[truth.tracked & raw.tracked]
    assert raw_err.max() > 2 * err.max()


def test_contact_frames_at_the_same_exposure_are_left_alone(gelslim3):
    """The real presses darken the gel a little (contact shading), which is not an exposure
    change: the frames come back unchanged."""
    ref, frames = gelslim3
    check = IlluminationCheck(ref, SPACING)
    assert check(frames) is frames and check.normalised == 0


def test_overexposed_frames_are_refused(gelslim3):
    ref, frames = gelslim3
    with pytest.raises(LightingError, match=r"frame 6 is overexposed: .* clipped at 255"):
        IlluminationCheck(ref, SPACING)(np.stack([_gain(f, 1.5) for f in frames]), first=6)


@pytest.mark.parametrize("g", [0.3, 3.0])
def test_far_exposure_is_refused(gelslim3, g: float):
    ref, frames = gelslim3
    with pytest.raises(LightingError, match="times as bright as the reference frame"):
        IlluminationCheck(ref, SPACING)(_gain(frames[:1], g))


def test_other_lighting_is_refused(gelslim3, real_data_dir: Path):
    """insertion_frame.jpg comes from another GelSlim 3.0 set-up: its lights fall differently
    (a block's background 26 % off ref.jpg's once the overall brightness matches)."""
    ref, _ = gelslim3
    other = _read(real_data_dir / "gelslim3" / "insertion_frame.jpg")
    with pytest.raises(LightingError, match="the lighting differs from the reference frame's"):
        IlluminationCheck(ref, SPACING)(other[None])


def _vignette(shape, strength: float) -> np.ndarray:
    h, w = shape[:2]
    yy, xx = np.mgrid[:h, :w]
    r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
    return (1 - strength * r2)[..., None]


@pytest.mark.parametrize("strength", [0.45, 0.55])
def test_changed_vignetting_is_normalised(gelslim3, strength: float):
    """A vignette that the reference lacks (the corners 45 % or 55 % darker) is normalised by
    the low-pass illumination: the presses track within 0.5 px of where they track without
    it, and the reference's copy stays without contact. Untouched, markers are lost or off by
    more than 2 px. The 0.5 px: normalising removes the contact's own shading too, which moves
    markers by up to 0.43 px (measured on these frames). The markers compared are those wholly
    in view, as above."""
    from tactinsert.tactile.tracking import MarkerTracker

    ref, frames = gelslim3
    tracker = MarkerTracker.from_reference(ref)
    truth = tracker.track(frames)
    vignetted = np.rint(frames * _vignette(ref.shape, strength)).astype(np.uint8)
    check = IlluminationCheck(ref, SPACING)
    res = tracker.track(check(vignetted))
    assert check.normalised == len(frames)
    assert not res.contact[0] and res.contact[1:].all()
    both = truth.tracked & res.tracked
    assert both.sum() >= 0.99 * truth.tracked.sum()
    whole = both & ~truth.truncated & ~res.truncated
    err = np.linalg.norm(res.positions - truth.positions, axis=-1)[whole]
    assert err.max() < 0.5, err.max()
    raw = tracker.track(vignetted)
    raw_both = truth.tracked & raw.tracked
    raw_err = np.linalg.norm(raw.positions - truth.positions, axis=-1)[raw_both]
    assert raw_err.max() > 2.0 or raw_both.sum() < both.sum()


def test_static_uneven_lighting_and_vignetting_are_tracked():
    """Synthetic frames lit from three sides in colour, with strong vignetting in the reference
    and every frame alike: markers moved by a known shift are tracked to within 0.5 px (the
    tracker's worst case on clean synthetic frames, tests/test_marker_track.py) and nothing is
    normalised or refused."""
    from tactinsert import _native
    from tactinsert.tactile.tracking import MarkerTracker

    p0 = np.asarray(_native.synth_lattice())
    h, w = 480, 640
    yy, xx = np.mgrid[:h, :w]
    vignette = 1 - 0.6 * (((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2))

    def frame(pos, seed):
        rgb = _native.synth_frame(pos, seed=seed, colored=True)
        return np.rint(rgb * vignette[..., None]).astype(np.uint8)

    shift = np.array([2.3, -1.4])
    ref = frame(p0, 1)
    frames = np.stack([frame(p0 + shift * t, 2 + k) for k, t in enumerate((0.5, 1.0))])
    tracker = MarkerTracker.from_reference(ref)
    check = IlluminationCheck(ref, tracker.reference.spacing)
    assert check(frames) is frames
    res = tracker.track(frames)
    inner = np.all(
        (tracker.reference.positions > 30) & (tracker.reference.positions < [610, 450]), 1
    )
    for k, t in enumerate((0.5, 1.0)):
        ok = res.tracked[k] & inner
        assert ok.sum() > 0.95 * inner.sum()
        err = np.linalg.norm(res.displacement[k][ok] - shift * t, axis=1)
        assert err.max() < 0.5, err.max()


def test_command_normalises_and_refuses(gelslim3, real_data_dir: Path, tmp_path: Path, capsys):
    """The command scales a darker recording back (and says how many frames it scaled) and
    refuses a reference from another set-up with the message; --lighting ignore tracks it."""
    import cv2

    ref, frames = gelslim3
    folder = tmp_path / "dark"
    folder.mkdir()
    cv2.imwrite(str(folder / "00.png"), ref[:, :, ::-1])
    for k, f in enumerate(frames[1:]):
        cv2.imwrite(str(folder / f"{k + 1:02d}.png"), _gain(f, 0.7)[:, :, ::-1])
    out = tmp_path / "out"
    assert main(["track", str(folder), "--out", str(out), "--no-images", "--no-progress"]) == 0
    assert "3 scaled to the reference's brightness" in capsys.readouterr().out
    other = real_data_dir / "gelslim3" / "insertion_frame.jpg"
    shutil.copy(other, folder / "99.jpg")
    args = ["track", str(folder), "--out", str(tmp_path / "o2"), "--no-progress"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "frame 4: the lighting differs" in err
    assert not (tmp_path / "o2" / "markers.csv").exists()  # nothing half-written
    assert not list((tmp_path / "o2").glob("*.mp4"))
    assert main([*args, "--lighting", "ignore"]) == 0
