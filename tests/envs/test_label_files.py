"""Support masks from labelling tools: LabelMe polygons, CVAT zips and PNG masks rasterise to the
pixels they draw, match the frames they name, and bad files are one-line errors."""

import io
import json
import zipfile

import cv2
import numpy as np
import pytest

from envs.config import ConfigError
from envs.label_files import (
    IGNORE,
    load_support_mask,
    match_frame,
    read_cvat_zip,
    read_label_sources,
    read_labelme,
    read_png_mask,
    write_labels,
    write_template,
)

W, H = 16, 12


def _labelme(path, shapes, w=W, h=H):
    path.write_text(json.dumps({"imageWidth": w, "imageHeight": h, "imagePath": "x.png", "shapes": shapes}))
    return path


def test_a_labelme_polygon_fills_the_pixels_it_outlines_later_shapes_win(tmp_path):
    f = _labelme(
        tmp_path / "frame-000002.json",
        [
            {"label": "floor", "points": [[2, 2], [9, 2], [9, 7], [2, 7]], "shape_type": "polygon"},
            {"label": "chair_leg", "points": [[4, 4], [5, 5]], "shape_type": "rectangle"},
            {"label": "ignore", "points": [[8, 6], [9, 7]], "shape_type": "rectangle"},
        ],
    )
    mask = read_labelme(f, size=(W, H))
    expected = np.zeros((H, W), np.uint8)
    expected[2:8, 2:10] = 1
    expected[4:6, 4:6] = 0
    expected[6:8, 8:10] = IGNORE
    np.testing.assert_array_equal(mask, expected)
    assert (read_labelme(f, background="ignore") == IGNORE).sum() == W * H - 6 * 8 + 4


def test_labelme_errors_name_the_file_and_the_problem(tmp_path):
    with pytest.raises(ConfigError, match="needs 3"):
        read_labelme(_labelme(tmp_path / "a.json", [{"label": "floor", "points": [[0, 0], [1, 1]]}]))
    with pytest.raises(ConfigError, match="shape_type 'mask'"):
        read_labelme(_labelme(tmp_path / "b.json", [{"label": "floor", "points": [[0, 0]], "shape_type": "mask"}]))
    with pytest.raises(ConfigError, match="not a LabelMe"):
        (tmp_path / "c.json").write_text("{")
        read_labelme(tmp_path / "c.json")
    floor = [{"label": "Free space", "points": [[0, 0], [3, 0], [3, 3]]}]
    with pytest.raises(ConfigError, match="16x12, the dataset's images are 32x24"):
        read_labelme(_labelme(tmp_path / "d.json", floor), size=(32, 24))
    with pytest.raises(ConfigError, match="background = 'wall'"):
        read_labelme(_labelme(tmp_path / "e.json", floor), background="wall")
    with pytest.raises(ConfigError, match="has no shapes"):  # an untouched template is not a label
        read_labelme(_labelme(tmp_path / "f.json", []))
    assert read_labelme(_labelme(tmp_path / "g.json", floor))[1, 2] == 1  # "Free space" is free


def _cvat(path, masks, labelmap="# label:color_rgb:parts:actions\nbackground:0,0,0::\nfloor:0,255,0::\n"):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("labelmap.txt", labelmap)
        for name, rgb in masks.items():
            zf.writestr(f"SegmentationClass/{name}.png", cv2.imencode(".png", rgb[..., ::-1])[1].tobytes())
    path.write_bytes(buf.getvalue())
    return path


def test_a_cvat_zip_maps_each_colour_through_its_labelmap(tmp_path):
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[6:, :] = (0, 255, 0)
    masks = read_cvat_zip(_cvat(tmp_path / "cvat.zip", {"frame-000003": rgb}))
    assert list(masks) == ["frame-000003"]
    assert (masks["frame-000003"][6:] == 1).all() and (masks["frame-000003"][:6] == 0).all()
    rgb[0, 0] = (9, 9, 9)
    with pytest.raises(ConfigError, match=r"colours \[\(9, 9, 9\)\] that labelmap.txt does not list"):
        read_cvat_zip(_cvat(tmp_path / "bad.zip", {"frame-000003": rgb}))
    with pytest.raises(ConfigError, match="labelmap.txt is unreadable"):
        read_cvat_zip(_cvat(tmp_path / "latin.zip", {}, labelmap=b"floor\xff:0,255,0::\n"))
    with pytest.raises(ConfigError, match="not a CVAT zip"):
        (tmp_path / "x.zip").write_bytes(b"PK truncated")
        read_cvat_zip(tmp_path / "x.zip")


def test_a_png_mask_keeps_255_as_ignore_and_rejects_other_values(tmp_path):
    m = np.zeros((H, W), np.uint8)
    m[5:, :] = 1
    m[0, :] = 255
    cv2.imwrite(str(tmp_path / "frame-000001.png"), m)
    np.testing.assert_array_equal(read_png_mask(tmp_path / "frame-000001.png"), m)
    m[3, 3] = 7
    cv2.imwrite(str(tmp_path / "bad.png"), m)
    with pytest.raises(ConfigError, match=r"holds values \[7\]"):
        read_png_mask(tmp_path / "bad.png")


def test_files_match_frames_by_number_or_by_stamp():
    assert match_frame("frame-000120", 200) == 120
    assert match_frame("frame_7", 200) == 7 and match_frame("42", 200) == 42
    stamps = np.array([10.0, 10.1, 10.2])
    assert match_frame("10.098", 3, stamps) == 1
    with pytest.raises(ConfigError, match="frames 0..199"):
        match_frame("frame-000200", 200)
    with pytest.raises(ConfigError, match="nearest: frame 2"):
        match_frame("11.5", 3, stamps)
    with pytest.raises(ConfigError, match="names no frame"):
        match_frame("kitchen", 3)


def test_a_template_round_trip_imports_the_drawn_polygon_and_skips_the_photo(tmp_path):
    rgb = np.full((H, W, 3), 128, np.uint8)
    (doc,) = write_template(tmp_path / "todo", {5: rgb})
    data = json.loads(doc.read_text())
    assert (data["imageWidth"], data["imageHeight"], data["imagePath"]) == (W, H, "frame-000005.png")
    data["shapes"] = [{"label": "floor", "points": [[0, 6], [15, 6], [15, 11], [0, 11]], "shape_type": "polygon"}]
    doc.write_text(json.dumps(data))
    write_template(tmp_path / "todo", {5: rgb})  # again: the drawn file is kept
    (lab,) = read_label_sources([tmp_path / "todo"], count=10, size=(W, H))
    assert lab.frame == 5 and lab.format == "labelme" and (lab.mask[6:] == 1).all() and (lab.mask[:6] == 0).all()
    root = tmp_path / "data"
    root.mkdir()
    write_labels(root, [lab])
    np.testing.assert_array_equal(load_support_mask(root, 5), lab.mask)
    with pytest.raises(ConfigError, match=r"frame 4 has no support label .* \(labelled frames: 5\)"):
        load_support_mask(root, 4)
    (root / "labels" / "index.json").write_text("{ truncated")
    with pytest.raises(ConfigError, match="index.json is corrupt"):
        load_support_mask(root, 5)


def test_a_frame_labelled_twice_is_an_error(tmp_path):
    _labelme(tmp_path / "frame-000001.json", [{"label": "floor", "points": [[0, 0], [3, 0], [3, 3]]}])
    cv2.imwrite(str(tmp_path / "1.png"), np.zeros((H, W), np.uint8))
    with pytest.raises(ConfigError, match="frame 1 is labelled twice"):
        read_label_sources([tmp_path / "frame-000001.json", tmp_path / "1.png"], count=3, size=(W, H))
