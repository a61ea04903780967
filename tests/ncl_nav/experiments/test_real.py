"""Real-data path on a small simulated dataset: label template → import → adapt → segment gives
masks for every frame, the mIoU the same adapted model scores when called directly, an overlay
video and a shield replay; bad input is a one-line error."""

import json
import shutil

import cv2
import numpy as np
import pytest

from envs.config import ConfigError
from envs.shards import read_shard
from ncl.metrics import SegMetrics
from ncl.weights import load_adapted
from ncl_nav.cli import main
from ncl_nav.experiments.real import (
    AdaptRun,
    Frames,
    LabelsImportRun,
    LabelsTemplateRun,
    SegmentRun,
    adapt_run,
    labels_import,
    labels_template,
    segment_run,
)


@pytest.fixture(scope="module")
def labelled(tiny_dataset, tmp_path_factory):
    """A copy of the tiny dataset with frames 0 and 20 labelled from their own ground truth (PNG)."""
    root = tmp_path_factory.mktemp("real") / "ds"
    shutil.copytree(tiny_dataset[0], root)
    masks = tmp_path_factory.mktemp("masks")
    frames = Frames(root)
    for i in (0, 20):
        cv2.imwrite(str(masks / f"frame-{i:06d}.png"), frames.get(i, "freespace"))
    result = labels_import(LabelsImportRun(sources=(str(masks),), data=str(root)))
    assert result["frames"] == [0, 20]
    return root


def test_a_template_writes_the_chosen_frames_ready_for_labelme(labelled, tmp_path):
    r = labels_template(LabelsTemplateRun(data=str(labelled), frames=(3, 7), out=str(tmp_path / "todo")))
    assert [p.split("/")[-1] for p in r["files"]] == ["frame-000003.json", "frame-000007.json"]
    doc = json.loads((tmp_path / "todo" / "frame-000003.json").read_text())
    img = cv2.imread(str(tmp_path / "todo" / doc["imagePath"]))[..., ::-1]
    np.testing.assert_array_equal(img, Frames(labelled).get(3, "rgb"))
    with pytest.raises(ConfigError, match="frame 999 is not in .* frames 0..59"):
        labels_template(LabelsTemplateRun(data=str(labelled), frames=(999,), out=str(tmp_path / "x")))


def test_adapt_then_segment_scores_every_frame_as_the_adapted_model_does(labelled, tmp_path):
    out = tmp_path / "adapted.safetensors"
    a = adapt_run(AdaptRun(data=str(labelled), support=(0, 20), method="ncl", epochs=3, out=str(out)))
    assert a["support"] == [0, 20] and out.is_file() and out.with_suffix(".json").is_file()
    seg = segment_run(SegmentRun(data=str(labelled), adapted=str(out), out=str(tmp_path / "seg")))
    assert seg["frames"] == 60 and len(list((tmp_path / "seg" / "masks").glob("*.png"))) == 60
    assert (tmp_path / "seg" / "overlay.mp4").stat().st_size > 0
    assert seg["support"] == [0, 20]
    # The same model called directly on the same frames, resized the same way, scores the same.
    adapted = load_adapted(out)
    size = (adapted.model.config.width, adapted.model.config.height)
    metrics = SegMetrics()
    for shard in sorted((labelled).glob("shard-*.npz")):
        arrays, _ = read_shard(shard)
        small = np.stack([cv2.resize(r, size, interpolation=cv2.INTER_AREA) for r in arrays["rgb"]])
        pred = adapted.predict(small, arrays["scan"].astype(np.float32))
        native = arrays["rgb"].shape[2:0:-1]
        pred = np.stack([cv2.resize(p, native, interpolation=cv2.INTER_NEAREST) for p in pred])
        metrics.update(pred, arrays["freespace"], arrays["labels"])
    assert seg["miou"] == pytest.approx(metrics.result()["miou"], abs=1e-9)
    assert 50.0 < seg["miou"] <= 100.0
    # A simulated drive has the camera's geometry and poses, but no recorded commands to replay.
    assert seg["shield"] == {"frames": 60, "skipped_no_pose": 0, "commanded": 0, "vetoed": 0}
    png = cv2.imread(str(tmp_path / "seg" / "masks" / "frame-000005.png"), cv2.IMREAD_UNCHANGED)
    assert png.shape == (48, 64) and set(np.unique(png)) <= {0, 1}


def test_adapting_on_an_unlabelled_frame_names_the_labelled_ones(labelled, tmp_path):
    with pytest.raises(ConfigError, match=r"frame 5 has no support label .* \(labelled frames: 0, 20\)"):
        adapt_run(AdaptRun(data=str(labelled), support=(5,), out=str(tmp_path / "a.safetensors")))
    with pytest.raises(ConfigError, match="must end in .safetensors"):
        AdaptRun(data=str(labelled), support=(0,), out=str(tmp_path / "a.pt"))


def test_the_cli_exits_2_with_one_line_on_bad_labels(labelled, tmp_path, capsys):
    bad = tmp_path / "frame-000001.png"
    cv2.imwrite(str(bad), np.full((48, 64), 7, np.uint8))
    assert main(["labels", "import", str(bad), "--data", str(labelled)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds values [7]" in err[0]
    assert {"0", "20"} <= json.loads((labelled / "labels" / "index.json").read_text()).keys()  # nothing lost


def test_simulated_labels_are_what_a_polygon_annotator_draws_and_import_by_name(labelled, tmp_path):
    from ncl_nav.experiments.real import LabelsSimulateRun, labels_simulate

    r = labels_simulate(LabelsSimulateRun(data=str(labelled), frames=(4,), out=str(tmp_path / "sim")))
    mask = cv2.imread(str(tmp_path / "sim" / "frame-000004.png"), cv2.IMREAD_UNCHANGED)
    truth = Frames(labelled).get(4, "freespace")
    drawn = mask != 255
    assert r["frames"] == [4] and 0 < (~drawn).mean() < 0.3  # an ignore band along the boundaries
    assert (mask[drawn] == truth[drawn]).mean() > 0.9
    labels_import(LabelsImportRun(sources=(str(tmp_path / "sim"),), data=str(labelled)))
    assert json.loads((labelled / "labels" / "index.json").read_text()).keys() == {"0", "4", "20"}


@pytest.mark.parametrize("encoding, tolerance", [("raw", 1.0), ("jpeg", 1.5)])
def test_a_bag_of_a_simulated_drive_segments_as_the_drive_itself(labelled, tmp_path, encoding, tolerance):
    """export-bag → bag import → segment scores (against the drive's ground truth, frames matched by
    stamp) what segmenting the drive itself scores, with the same adapted model."""
    from envs.bagfiles import BagExportConfig, BagImportConfig, export_bag, import_bags

    bag = tmp_path / "drive.bag"
    summary = export_bag(labelled, bag, BagExportConfig(image_encoding=encoding))
    # Frames that share one revolution of the 5.5-Hz scanner publish it once, as a driver would.
    assert summary["shared_scans"] > 0 and summary["topics"]["/scan"] == summary["frames"] - summary["shared_scans"]
    topic = "/camera/image_raw/compressed" if encoding == "jpeg" else "/camera/image_raw"
    imported = tmp_path / "imported"
    import_bags(
        BagImportConfig(
            bags=(str(bag),), image_topic=topic, camera_info_topic="/camera/camera_info", odom_topic="/odom", slop=0.2
        ),
        imported,
    )
    adapted = tmp_path / "adapted.safetensors"
    adapt_run(AdaptRun(data=str(labelled), support=(0, 20), method="ncl", epochs=3, out=str(adapted)))
    segment_run(SegmentRun(data=str(labelled), adapted=str(adapted), out=str(tmp_path / "n"), video=False))
    via_bag = segment_run(
        SegmentRun(data=str(imported), adapted=str(adapted), truth=str(labelled), out=str(tmp_path / "b"), video=False)
    )
    # The simulated A1 turns at 5.5 Hz: about every other 10-Hz image gets a scan of its own.
    drive, bag = Frames(labelled), Frames(imported)
    kept = [int(np.argmin(np.abs(drive.stamps() - t))) for t in bag.stamps()]
    assert via_bag["labelled_frames"] == len(bag) >= 0.4 * len(drive)
    native, own = SegMetrics(), 0
    for i, k in enumerate(kept):
        mask = cv2.imread(str(tmp_path / "n" / "masks" / f"frame-{k:06d}.png"), cv2.IMREAD_UNCHANGED)
        native.update(mask, drive.get(k, "freespace"), drive.get(k, "labels"))
        if encoding == "raw" and np.array_equal(bag.get(i, "scan"), drive.get(k, "scan")):
            # The same image and the same scan: the same mask, pixel for pixel.
            imported_mask = cv2.imread(str(tmp_path / "b" / "masks" / f"frame-{i:06d}.png"), cv2.IMREAD_UNCHANGED)
            np.testing.assert_array_equal(imported_mask, mask)
            own += 1
    assert encoding != "raw" or own >= 0.3 * len(bag)
    # The rest were paired with the revolution that ended just after the image (ApproximateTime
    # takes the nearest stamp): a scan up to 0.1 s off, which moves mIoU by a fraction of a point.
    assert via_bag["miou"] == pytest.approx(native.result()["miou"], abs=tolerance)
    # The bag carries odometry and the camera's geometry: the shield replays every frame's twist.
    assert via_bag["shield"]["commanded"] == via_bag["frames"]


def _replay():
    from envs.specs import CalibratedCamera, CameraConfig, LidarConfig
    from ncl_nav.experiments.real import Replay

    cam = CameraConfig()
    return Replay(
        (CalibratedCamera.from_matrices(cam.width, cam.height, cam.intrinsics, cam.extrinsics), LidarConfig(), 0.0)
    ), cam


def test_the_shield_replay_vetoes_driving_into_what_the_mask_and_scan_show():
    replay, cam = _replay()
    free = np.ones((cam.height, cam.width), np.uint8)
    blocked = free.copy()
    blocked[-cam.height // 3 :] = 0  # the floor right ahead is an obstacle
    scan = np.full(360, 5.0, np.float32)
    scan[0] = 0.6  # and the lidar sees it 0.6 m ahead
    replay.step(0, free, np.full(360, 5.0, np.float32), (0.0, 0.0, 0.0), (0.5, 0.0))
    replay.step(1, blocked, scan, (0.05, 0.0, 0.0), (1.0, 0.0))
    replay.step(2, blocked, scan, (float("nan"),) * 3, (1.0, 0.0))  # odometry gap: not replayed
    replay.step(3, blocked, scan, (0.05, 0.0, 0.0), (0.0, 0.0))  # standing still
    replay.step(4, blocked, scan, (0.05, 0.0, 0.0), (0.0, 1.0))  # then turning in place from rest is fine
    assert [r["vetoed"] for r in replay.rows] == [False, True, False, False]
    assert replay.skipped == 1


def test_the_replay_is_disabled_without_the_lidar_mount_and_scans_read_on_the_models_scale():
    from ncl.weights import load
    from ncl_nav.experiments.real import _geometry, _model_scans

    cam = {"intrinsics": np.eye(3).tolist(), "extrinsics_base_from_camera": np.eye(4).tolist()}
    manifest = {"config": {"camera": cam, "lidar": {"num_beams": 360, "max_range": 12.0, "bearings_frame": "laser"}}}
    geometry, why = _geometry(manifest, (160, 120))
    assert geometry is None and "lidar's mount on the robot is unknown" in why
    scans = _model_scans(np.array([[0.5, 7.0, 12.0]]), load("ncl"))
    np.testing.assert_array_equal(scans, [[0.5, 5.0, 5.0]])  # a 12-m scanner's no return is the model's
