"""``ncl-nav bag import`` as a command: input refused before the bags' messages are read prints its
one-line error and no progress bar; with --json the last stdout line is the error; a good import shows
its bar."""

import json

import numpy as np
import pytest

from envs.bagfiles import IMAGE, SCAN, BagImportConfig, BagWriter
from envs.config import ConfigError
from ncl_nav.cli import main
from ncl_nav.experiments.bags import BagImportRun, import_bag_run

T0 = 1_000 * 10**9


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """A ROS 2 bag of three 8x6 images, each with a scan of its own stamp."""
    path = tmp_path_factory.mktemp("bags") / "drive"
    with BagWriter(path) as w:
        for i in range(3):
            t = T0 + i * 100_000_000
            image = {"header": {"stamp": t}, "height": 6, "width": 8, "encoding": "rgb8", "step": 24}
            w.write("/camera/image_raw", IMAGE, t, {**image, "data": np.full(6 * 24, i, np.uint8)})
            w.write(
                "/scan", SCAN, t, {"header": {"stamp": t}, "angle_increment": 0.1, "range_max": 5.0, "ranges": [1.0]}
            )
    return path


def _run(bag, out, **options) -> dict:
    return import_bag_run(BagImportRun(bag=BagImportConfig(bags=(str(bag),), **options), out=str(out)))


def test_a_good_import_shows_its_bar(bag, tmp_path, capsys):
    assert _run(bag, tmp_path / "ds")["samples"] == 3
    assert "importing" in capsys.readouterr().err


@pytest.mark.parametrize(
    "options, match",
    [
        ({"bags": ("missing.bag",)}, "bag missing.bag does not exist"),
        ({"scan_topic": "/nope"}, "scan topic /nope is not in"),
    ],
)
def test_input_refused_before_reading_prints_no_bar(bag, tmp_path, capsys, options, match):
    config = {"bags": (str(bag),), **options}
    with pytest.raises(ConfigError, match=match):
        import_bag_run(BagImportRun(bag=BagImportConfig(**config), out=str(tmp_path / "ds")))
    assert capsys.readouterr().err == ""
    assert not (tmp_path / "ds").exists()


def test_a_bag_import_error_with_json_ends_stdout_with_the_error(bag, tmp_path, capsys):
    code = main(["bag", "import", str(bag), "--out", str(tmp_path / "ds"), "--scan-topic", "/nope", "--json"])
    captured = capsys.readouterr()
    assert code == 2
    last = json.loads(captured.out.strip().splitlines()[-1])
    assert set(last) == {"error"} and last["error"].startswith("scan topic /nope is not in")
    assert captured.err.strip().splitlines() == [f"ncl-nav: error: {last['error']}"]  # one line, no bar


def test_slop_0_is_accepted_and_a_negative_slop_names_the_rule(bag, tmp_path, capsys):
    assert main(["bag", "import", str(bag), "--out", str(tmp_path / "ds"), "--slop", "0", "--quiet"]) == 0
    assert "(slop 0.0 s)" in capsys.readouterr().out
    assert main(["bag", "import", str(bag), "--out", str(tmp_path / "x"), "--slop", "-1"]) == 2
    assert capsys.readouterr().err.strip() == "ncl-nav: error: --slop -1.0: slop = -1.0 must be at least 0.0"
