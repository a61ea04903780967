"""Dataset generation: round trip, determinism, atomic shards, resume, bad input."""

import hashlib
import os
import signal
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from envs import semantics as sem
from envs import shards as shards_mod
from envs.dataset import DatasetConfig, chair_leg_widths, generate, parse_resolution, plan_shards
from envs.shards import read_shard, shard_name

ROOT = Path(__file__).resolve().parents[2]


def _digests(root: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.glob("shard-*.npz"))}


def test_round_trip(tiny_dataset):
    root, manifest = tiny_dataset
    from tests.conftest import TINY

    assert manifest["status"] == "complete" and manifest["total_samples"] == TINY.samples
    assert [s["domain"] for s in manifest["shards"]] == ["office", "office", "lab", "lab"]
    arrays, meta = read_shard(root / manifest["shards"][0]["file"])
    n = meta["count"]
    assert arrays["rgb"].shape == (n, 48, 64, 3) and arrays["rgb"].dtype == np.uint8
    assert arrays["scan"].shape == (n, 360) and arrays["scan"].dtype == np.float32
    assert arrays["labels"].shape == (n, 48, 64) and arrays["pose"].shape == (n, 3)
    assert np.array_equal(arrays["freespace"], sem.freespace(arrays["labels"]))
    assert arrays["scan_class"].max() < sem.NUM_CLASSES
    cam = manifest["config"]["camera"]
    assert cam["width"] == 64 and len(cam["intrinsics"]) == 3 and manifest["config"]["lidar"]["num_beams"] == 360


def test_frames_come_from_a_driven_collision_free_trajectory(tiny_dataset):
    root, manifest = tiny_dataset
    arrays, meta = read_shard(root / manifest["shards"][0]["file"], ("pose",))
    steps = np.linalg.norm(np.diff(arrays["pose"][:, :2], axis=0), axis=1)
    assert steps.max() < 0.15  # 10 Hz control at <= 1 m/s: no teleporting camera
    assert meta["contacts"] == 0 and manifest["stats"]["contacts"] == 0
    assert sum(s["distance_m"] for s in manifest["shards"]) > 0.3  # short drives: mostly turning off


def test_freespace_fraction_is_sane(tiny_dataset):
    _, manifest = tiny_dataset
    for name, d in manifest["stats"]["per_domain"].items():
        assert 0.2 < d["freespace_fraction"] < 0.9, (name, d["freespace_fraction"])


def test_same_seed_is_byte_identical_and_independent_of_workers(tiny_dataset, tmp_path):
    from tests.conftest import TINY

    root, _ = tiny_dataset
    generate(TINY, tmp_path / "again", workers=2)
    assert _digests(tmp_path / "again") == _digests(root)
    other = replace(TINY, seed=8, samples=15, domains="office")
    generate(other, tmp_path / "other")
    assert _digests(tmp_path / "other")["shard-00000.npz"] != _digests(root)["shard-00000.npz"]


def test_failed_write_leaves_no_partial_shard(tmp_path, monkeypatch):
    cfg = DatasetConfig(domains="office", samples=10, resolution=(32, 24), seed=1, samples_per_shard=5)
    calls = {"n": 0}
    real = np.lib.format.write_array

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] == 9:  # mid-way through the second shard
            raise OSError("disk full")
        return real(*a, **k)

    monkeypatch.setattr(shards_mod.np.lib.format, "write_array", flaky)
    with pytest.raises(OSError, match="disk full"):
        generate(cfg, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["manifest.json", shard_name(0)]
    monkeypatch.undo()
    manifest = generate(cfg, tmp_path)  # resumes with the missing shard only
    assert manifest["total_samples"] == 10 and len(list(tmp_path.glob("shard-*.npz"))) == 2


def test_killed_generation_resumes_to_identical_bytes(tmp_path):
    cfg = "DatasetConfig(domains='lab', samples=48, resolution=(32, 24), seed=3, samples_per_shard=8)"
    # The process kills itself (SIGKILL: no cleanup runs) as it reports its second shard, so the
    # kill lands mid-run on any machine, fast or slow.
    killer = textwrap.dedent(f"""
        import os, signal
        from envs.dataset import DatasetConfig, generate
        done = []
        def progress(n):
            done.append(n)
            if sum(done) == 16:  # two 8-sample shards written
                os.kill(os.getpid(), signal.SIGKILL)
        generate({cfg}, {str(tmp_path / "killed")!r}, progress=progress)
    """)
    script = textwrap.dedent(f"""
        from envs.dataset import DatasetConfig, generate
        generate({cfg}, {str(tmp_path / "killed")!r})
    """)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", killer], env=env, cwd=ROOT)
    assert proc.returncode == -signal.SIGKILL
    killed = tmp_path / "killed"
    present = sorted(killed.glob("shard-*.npz"))
    assert len(present) == 2, "the kill should land mid-run"
    for p in present:  # whatever has a final name is a complete, readable shard
        read_shard(p)
    subprocess.run([sys.executable, "-c", script], env=env, cwd=ROOT, check=True)
    generate(eval(cfg), tmp_path / "clean")
    assert not list(killed.glob(".*.tmp"))
    assert _digests(killed) == _digests(tmp_path / "clean")


def test_changed_settings_on_an_existing_dataset_are_refused(tiny_dataset):
    from tests.conftest import TINY

    root, _ = tiny_dataset
    before = _digests(root)
    with pytest.raises(ValueError, match="different settings.*samples"):
        generate(replace(TINY, samples=80), root)
    assert _digests(root) == before  # nothing lost


@pytest.mark.parametrize("samples", [0, -3, 2.5, "10", True])
def test_bad_sample_counts(samples):
    with pytest.raises(ValueError, match="samples"):
        DatasetConfig(samples=samples)


@pytest.mark.parametrize("field, value", [("seed", -1), ("samples_per_shard", True), ("frame_every", 0)])
def test_bad_seed_and_shard_options(field, value):
    with pytest.raises(ValueError, match=field):
        DatasetConfig(**{field: value})


def test_same_domain_file_via_another_path_resumes(tmp_path, monkeypatch):
    (tmp_path / "d.toml").write_text('name = "mine"\nextends = "lab"\n')
    monkeypatch.chdir(tmp_path)
    cfg = DatasetConfig(domains="d.toml", samples=4, resolution=(32, 24), samples_per_shard=2)
    generate(cfg, tmp_path / "out")
    again = generate(replace(cfg, domains=str(tmp_path / "d.toml")), tmp_path / "out")
    assert again["total_samples"] == 4


def test_bad_workers_and_resolution(tmp_path):
    with pytest.raises(ValueError, match="workers"):
        generate(DatasetConfig(samples=2), tmp_path, workers=0)
    with pytest.raises(ValueError, match="160x120"):
        parse_resolution("160-120")
    with pytest.raises(ValueError, match="resolution"):
        DatasetConfig(resolution=(4, 120))


def test_plan_splits_samples_evenly():
    plans = plan_shards(DatasetConfig(samples=1001, samples_per_shard=300), 3)
    per = [sum(p.count for p in plans if p.domain == d) for d in range(3)]
    assert per == [334, 334, 333] and sum(per) == 1001
    assert max(p.count for p in plans) == 300 and [p.index for p in plans] == list(range(len(plans)))


def test_chair_leg_width_histogram():
    labels = np.zeros((2, 6), dtype=np.uint8)
    labels[0, 1] = sem.CHAIR_LEG
    labels[0, 3:5] = sem.CHAIR_LEG
    labels[1, 0:3] = sem.CHAIR_LEG
    hist = chair_leg_widths(labels)
    assert hist[:3].tolist() == [1, 1, 1] and hist.sum() == 3


def _damaged_copy(tiny_dataset, tmp_path) -> Path:
    import shutil

    root, _ = tiny_dataset
    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    return copy


def test_check_shard_names_what_is_wrong(tiny_dataset, tmp_path):
    from envs.shards import check_dataset, check_shard, write_shard

    root = _damaged_copy(tiny_dataset, tmp_path)
    assert check_dataset(root) == {}
    good = root / shard_name(0)
    assert check_shard(good, 15, (64, 48), 360) is None
    assert check_shard(good, 14) == "holds 15 frames, the manifest expects 14"
    assert "rgb has shape 15×48×64×3, expected 15×24×32×3" in check_shard(good, 15, (32, 24))
    assert "scan has shape 15×360, expected 15×90" in check_shard(good, 15, (64, 48), 90)
    assert check_shard(root / "nope.npz") == "missing"
    data = good.read_bytes()
    (root / "cut.npz").write_bytes(data[: len(data) // 2])
    assert check_shard(root / "cut.npz").startswith("unreadable")
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF  # inside a compressed array: its checksum no longer holds
    (root / "flip.npz").write_bytes(bytes(flipped))
    assert check_shard(root / "flip.npz").startswith("unreadable")
    arrays, meta = read_shard(good, shards_mod.ARRAYS)
    write_shard(root / "short.npz", {**arrays, "pose": arrays["pose"][:3]}, meta)
    assert check_shard(root / "short.npz") == "pose has shape 3×3, expected 15×3"
    write_shard(root / "float.npz", {**arrays, "labels": arrays["labels"].astype(np.float32)}, meta)
    assert check_shard(root / "float.npz") == "labels is float32, expected uint8"


def test_resume_rebuilds_a_truncated_shard_and_names_it(tiny_dataset, tmp_path):
    from envs.shards import check_dataset, read_meta
    from tests.conftest import TINY

    root = _damaged_copy(tiny_dataset, tmp_path)
    before = _digests(root)
    bad = root / shard_name(1)
    bad.write_bytes(bad.read_bytes()[:1000])  # a copy cut short
    with pytest.raises(ValueError, match=f"{shard_name(1)} is not a valid ncl-nav shard"):
        read_meta(bad)  # one line naming the file, not zipfile's BadZipFile
    assert list(check_dataset(root)) == [shard_name(1)]
    heard = []
    manifest = generate(TINY, root, on_bad_shard=lambda name, why: heard.append((name, why)))
    assert [name for name, _ in heard] == [shard_name(1)] and heard[0][1].startswith("unreadable")
    assert _digests(root) == before and check_dataset(root) == {}  # rebuilt to the same bytes
    assert manifest["status"] == "complete" and manifest["total_samples"] == TINY.samples
    bad.write_bytes(bad.read_bytes()[:1000])
    with pytest.warns(UserWarning, match=f"{shard_name(1)}: unreadable.*rebuilding it"):
        generate(TINY, root)  # without a listener: a warning
    assert _digests(root) == before


def test_resume_rebuilds_a_shard_of_another_plan(tiny_dataset, tmp_path):
    from tests.conftest import TINY

    root = _damaged_copy(tiny_dataset, tmp_path)
    before = _digests(root)
    (root / shard_name(0)).write_bytes((root / shard_name(1)).read_bytes())  # same shapes, wrong building
    heard = []
    generate(TINY, root, on_bad_shard=lambda name, why: heard.append((name, why)))
    assert heard == [(shard_name(0), "belongs to another shard or dataset (its index or seeds differ)")]
    assert _digests(root) == before


# -- the manifest: validated once, where it is read -----------------------------------------------


def _manifest_copy(tiny_dataset) -> dict:
    import copy

    return copy.deepcopy(tiny_dataset[1])


def _pop(*keys):
    def edit(m):
        *path, last = keys
        for k in path:
            m = m[k]
        del m[last]

    return edit


def _put(value, *keys):
    def edit(m):
        *path, last = keys
        for k in path:
            m = m[k]
        m[last] = value

    return edit


@pytest.mark.parametrize(
    "edit, message",
    [
        (_pop("stats"), "missing required key 'stats'"),
        (_pop("shards"), "missing required key 'shards'"),
        (_pop("config"), "missing required key 'config'"),
        (_pop("config", "lidar", "num_beams"), "config.lidar: missing required key 'num_beams'"),
        (_pop("shards", 1, "count"), "shards[1]: missing required key 'count'"),
        (_put({"a": 1}, "shards"), "shards must be a list, got an object"),
        (_put([], "shards"), "shards must not be empty"),
        (_put("eight", "total_samples"), "total_samples = 'eight' must be a number"),
        (_put(-5, "total_samples"), "total_samples = -5 must be at least 1"),
        (_put(59, "total_samples"), "total_samples = 59 but the 4 shards hold 60 frames"),
        (_put(float("nan"), "stats", "contacts"), "stats.contacts = nan must be a finite number"),
        (_put(-1, "shards", 2, "count"), "shards[2].count = -1 must be at least 1"),
        (
            _put("../elsewhere.npz", "shards", 0, "file"),
            "shards[0].file = '../elsewhere.npz' must be the name of a file",
        ),
        (_put("shard-00000.npz", "shards", 3, "file"), "shards[3].file = 'shard-00000.npz' is also an earlier shard's"),
        (_put("zoo", "shards", 0, "domain"), "shards[0].domain = 'zoo' is not one of config.domains: office, lab"),
        (_put([64], "config", "resolution"), r"config.resolution = [64] must have 2 values"),
        (_put(0, "config", "lidar", "num_beams"), "config.lidar.num_beams = 0 must be at least 1"),
        (_put(1.5, "stats", "per_domain", "lab", "freespace_fraction"), "per_domain.lab.freespace_fraction = 1.5"),
        (_put([1, 2], "stats", "per_domain"), "stats.per_domain must be an object, got a list"),
        (_put({"x": 1}, "config", "generator_version"), "config.generator_version must be a single value"),
    ],
)
def test_a_bad_manifest_is_one_line_naming_the_field(tiny_dataset, edit, message):
    from envs.config import ConfigError
    from envs.shards import validate_manifest

    m = _manifest_copy(tiny_dataset)
    edit(m)
    with pytest.raises(ConfigError) as err:
        validate_manifest(m, "ds/manifest.json")
    assert str(err.value).startswith("ds/manifest.json: ") and message in str(err.value)
    assert "\n" not in str(err.value) and len(str(err.value)) < 200


def test_manifests_of_older_generators_and_of_bag_imports_still_load(tiny_dataset):
    """What generator 1.0 wrote (no domain_sources, sensors or sensor_stream; shards naming their
    domain's source) and what bag import writes (no seed, an unknown field of view, per-shard
    stamps instead of seeds) are both manifests."""
    from envs.shards import validate_manifest

    old = _manifest_copy(tiny_dataset)
    old["config"]["generator_version"] = "1.0"
    for key in ("domain_sources",):
        old.pop(key)
    for key in ("sensors", "sensor_stream"):
        old["config"].pop(key, None)
    for s in old["shards"]:
        s["domain_source"] = "builtin"
    assert validate_manifest(old).config.generator_version == "1.0"
    bag = _manifest_copy(tiny_dataset)
    bag["config"].update(generator_version="bag-import-1.0", domains=["bag:run"], seed=None, sensors="recorded")
    bag["config"]["camera"].update(hfov_deg=0.0, intrinsics=None)
    bag["source"] = {"bags": [{"path": "run.bag", "format": "ros1"}]}
    per = {"samples": 60, "buildings": 4, "freespace_fraction": 0.0, "chair_leg_pixel_fraction": 0.0}
    per.update(chair_leg_widths=[0] * 12, contacts=0, distance_m=1.5, labelled_frames=0)
    bag["stats"] = {"per_domain": {"bag:run": per}, "chair_leg_widths": [0] * 12, "chair_leg_width_median_px": None}
    bag["stats"]["contacts"] = 0
    for k, s in enumerate(bag["shards"]):
        bag["shards"][k] = {"file": s["file"], "index": k, "domain": "bag:run", "building": k, "count": s["count"]}
        bag["shards"][k].update(
            first_stamp=1.0 * k, last_stamp=1.0 * k + 0.5, distance_m=0.4, contacts=0, odometry=True
        )
    m = validate_manifest(bag)
    assert m.config.seed is None and m.total_samples == 60 and m.shards[3].index == 3


def test_load_manifest_says_what_is_missing(tiny_dataset, tmp_path):
    from envs.config import ConfigError
    from envs.shards import load_manifest

    with pytest.raises(FileNotFoundError) as err:
        load_manifest(tmp_path / "nowhere")
    assert "nowhere: the directory does not exist" in str(err.value) and "`ncl-nav bag import`" in str(err.value)
    with pytest.raises(FileNotFoundError, match="manifest.json is missing.*dataset generate.*bag import"):
        load_manifest(tmp_path)
    (tmp_path / "a-file").write_text("x")
    with pytest.raises(ConfigError, match="a-file is a file, not a dataset directory"):
        load_manifest(tmp_path / "a-file")
    for text, why in (("{", "is not a readable manifest"), ("[1]", "is not a manifest"), (b"\xff", "not UTF-8")):
        (tmp_path / "manifest.json").write_bytes(text.encode() if isinstance(text, str) else text)
        with pytest.raises(ConfigError, match=why):
            load_manifest(tmp_path)


def test_verify_and_resume_refuse_a_manifest_that_does_not_add_up(tiny_dataset, tmp_path):
    import json

    from envs.config import ConfigError
    from envs.shards import check_dataset
    from tests.conftest import TINY

    root = _damaged_copy(tiny_dataset, tmp_path)
    m = json.loads((root / "manifest.json").read_text())
    m["total_samples"] = -5
    (root / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ConfigError, match="total_samples = -5"):
        check_dataset(root)  # not "all shards intact"
    before = _digests(root)
    (root / "manifest.json").write_text('{"status": "complete", "config": ')  # cut short
    with pytest.raises(ConfigError, match="manifest.json is not a readable manifest"):
        generate(TINY, root)
    assert _digests(root) == before and (root / "manifest.json").read_text().endswith('"config": ')
