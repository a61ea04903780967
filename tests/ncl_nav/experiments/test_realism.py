"""``fss realism``: each effect gets its own recording, label effects share the ideal one, and the
table has a row per effect and method."""

from __future__ import annotations

import dataclasses
import json

from ncl.evaluate import EvalConfig
from ncl_nav.experiments.realism import EFFECTS, RealismRun, realism


def test_realism_records_each_effect_and_tabulates_it(tmp_path):
    names = ("ideal", "camera: JPEG q80", "labels: polygon")
    run = RealismRun(
        methods=("vision",),
        effects=names,
        frames_per_domain=30,
        eval=EvalConfig(shots=(1,), seeds=1, episodes_per_domain=1, queries=3, min_gap=5),
        workers=1,
        threads=1,
        data_dir=str(tmp_path / "data"),
        out=str(tmp_path / "out"),
        quiet=True,
    )
    r = realism(run)
    assert [row["effect"] for row in r["rows"]] == list(names)
    assert sorted(p.name for p in (tmp_path / "data").iterdir()) == ["camera-jpeg-q80", "ideal"]  # polygon: ideal data
    jpeg = json.loads((tmp_path / "data" / "camera-jpeg-q80" / "manifest.json").read_text())["config"]
    assert jpeg["camera"]["imaging"]["jpeg_quality"] == 80 and jpeg["lidar"]["rate_hz"] == 0.0
    ideal, _, poly = r["rows"]
    assert ideal["miou"] != poly["miou"]  # the same frames, other support labels
    text = (tmp_path / "out" / "realism.md").read_text()
    assert "| labels: polygon |" in text and "chair-leg recall" in text
    assert {e.name for e in EFFECTS} >= set(names) and EFFECTS[-1].sensors == "realistic"
    assert "ncl-nav fss realism` at commit" in text

    # A rerun reuses every stored effect: same rows, and no recording is touched (deleted here).
    for d in (tmp_path / "data").iterdir():
        for f in d.iterdir():
            f.unlink()
    again = realism(run)
    assert again["rows"] == r["rows"]
    # Other evaluation settings are not served from the store.
    other = realism(dataclasses.replace(run, effects=("ideal",), eval=dataclasses.replace(run.eval, queries=4)))
    assert other["rows"][0]["miou"] is not None and (tmp_path / "data" / "ideal" / "manifest.json").is_file()
