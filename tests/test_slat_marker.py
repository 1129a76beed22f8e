"""Marker detection on frames and `rig track` from a recording."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from track.marker import MarkerSpec, detect_marker


def _frame(centre, radius=6.0, colour=(0, 0, 255), size=(240, 320), noise=8, seed=0):
    rng = np.random.default_rng(seed)
    img = np.clip(rng.normal(110, noise, (*size, 3)), 0, 255).astype(np.uint8)
    # draw at 16x sub-pixel precision so the true centre is not on the pixel grid
    c = tuple(round(v * 16) for v in centre)
    cv2.circle(img, c, int(radius * 16), colour, -1, lineType=cv2.LINE_AA, shift=4)
    return img


@pytest.mark.parametrize("centre", [(100.3, 80.7), (20.55, 200.2), (300.9, 15.4)])
def test_red_marker_found_to_a_tenth_of_a_pixel(centre):
    uv = detect_marker(_frame(centre))
    assert uv is not None
    assert np.linalg.norm(uv - centre) < 0.15


def test_absent_marker_and_wrong_colour_give_none():
    assert detect_marker(_frame((100, 100), radius=0.0)) is None
    assert detect_marker(_frame((100, 100), colour=(255, 0, 0))) is None     # blue, not red
    assert detect_marker(np.zeros((50, 60), np.uint8)) is None               # grey frame


def test_largest_blob_wins_over_speckle():
    img = _frame((150.2, 120.6), radius=7)
    img[10, 10] = img[30, 200] = (0, 0, 255)          # isolated false pixels
    uv = detect_marker(img)
    assert np.linalg.norm(uv - (150.2, 120.6)) < 0.2


def test_green_spec_parse_and_errors():
    spec = MarkerSpec.parse("50-70:100:60")
    uv = detect_marker(_frame((60.4, 90.1), colour=(0, 255, 0)), spec)
    assert np.linalg.norm(uv - (60.4, 90.1)) < 0.15
    for bad in ("abc", "10-200", "5-9:300"):
        with pytest.raises(ValueError):
            MarkerSpec.parse(bad)


def _recording(tmp_path, poster=None):
    """Two cameras' recording of a marker moving 0.1 m per frame (``poster``: a bigger red
    disc that stays put in every frame of cam0); returns (rec, intrinsics dir, truth)."""
    import json

    from track.observation import camera_model

    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    model = camera_model(K, [], (320, 240), 2.5, np.deg2rad(35), 1.0)
    poses = {"cam0": np.array([0.0, 0.0, 0.0]), "cam1": np.array([0.5, 3.5, -1.2])}
    rec = tmp_path / "rec"
    cams = {}
    truth = {}
    for n, pose in poses.items():
        (rec / n).mkdir(parents=True)
        rows = ["index,timestamp_ns,file"]
        for i in range(6):
            obj = np.array([2.0 + 0.1 * i, 0.3 + 0.05 * i])
            uv, ok = model.project(obj, pose)
            img = _frame(tuple(uv), radius=4, size=(240, 320), seed=i)
            if not (ok and model.in_image(uv, 6)):
                img = _frame((10, 10), radius=0, size=(240, 320), seed=i)
            else:
                truth[(n, i)] = uv
            if poster is not None and n == "cam0":
                cv2.circle(img, poster, 9, (0, 0, 255), -1)
            cv2.imwrite(str(rec / n / f"{i:04d}.png"), img)
            rows.append(f"{i},{1_000_000_000 + i * 100_000_000},{i:04d}.png")
        (rec / n / "frames.csv").write_text("\n".join(rows) + "\n")
        cams[n] = {"width": 320, "height": 240}
    (rec / "recording.json").write_text(json.dumps(
        {"format": "rig-recording", "version": 1, "cameras": cams, "meta": {}}))
    intr = tmp_path / "intr"
    intr.mkdir()
    for n in poses:
        (intr / f"{n}.json").write_text(json.dumps(
            {"camera": n, "image_size": [320, 240], "K": K.tolist(), "dist": [0, 0, 0, 0, 0]}))
    (tmp_path / "rig.toml").write_text(
        "[room]\nmin = [0.0, 0.0, 0.0]\nmax = [8.0, 6.0, 3.0]\n"
        + "".join(f'[cameras.{n}]\nurl = "replay://{rec}#{n}"\nposition_m = [0, 0, 2.5]\n'
                  f"tilt_deg = 35.0\n" for n in poses))
    return rec, intr, truth


def test_rig_track_writes_scenario_from_recording(tmp_path):
    from conftest import run_rig

    from track.scenario import read_scenario

    rec, intr, truth = _recording(tmp_path)
    p = run_rig("track", rec, "--intrinsics", intr, "--rig", tmp_path / "rig.toml",
                "--out", tmp_path / "scen", "-q")
    assert p.returncode == 0, p.stderr
    sc = read_scenario(tmp_path / "scen")
    assert sc.t.size == len(truth) > 0
    for t, c, uv in zip(sc.t, sc.cam, sc.uv):
        assert np.linalg.norm(uv - truth[(sc.camera_names[c], int(t))]) < 0.3
    assert abs(sc.cameras["cam1"].height - 2.5) < 1e-12
    p = run_rig("track", rec, "--intrinsics", tmp_path, "--rig", tmp_path / "rig.toml",
                "--out", tmp_path / "scen2")
    assert p.returncode == 2 and "error:" in p.stderr


def test_rig_track_ignores_red_that_stays_put(tmp_path):
    """A red poster bigger than the marker in every frame of cam0: gated by change against
    the empty room the marker is found, by colour alone (--no-background) the poster is."""
    from conftest import run_rig

    from track.scenario import read_scenario

    poster = (290, 40)
    rec, intr, truth = _recording(tmp_path, poster=poster)
    for flag, want_marker in (((), True), (("--no-background",), False)):
        out = tmp_path / f"scen{len(flag)}"
        p = run_rig("track", rec, "--intrinsics", intr, "--rig", tmp_path / "rig.toml",
                    "--out", out, "-q", *flag)
        assert p.returncode == 0, p.stderr
        sc = read_scenario(out)
        c0 = sc.camera_names.index("cam0")
        uv0 = sc.uv[sc.cam == c0]
        assert len(uv0) > 0
        if want_marker:
            assert len(uv0) == sum(1 for n, _ in truth if n == "cam0")
            for t, uv in zip(sc.t[sc.cam == c0], uv0):
                assert np.linalg.norm(uv - truth[("cam0", int(t))]) < 0.3
        else:
            assert np.all(np.linalg.norm(uv0 - np.array(poster), axis=1) < 1.0)
