"""A sweep's store: what is read back is checked (a damaged file is run again, counted as run and
named in a warning, and kept until its replacement is written), two runs on one store share the
work through per-item locks, and a failed item is named readably while the others stay stored."""

from __future__ import annotations

import fcntl
import importlib
import json
import os
import sys
from pathlib import Path

import pytest

from ncl_nav.experiments.execution import ExecutionConfig, SweepError, WorkItem, run_items
from ncl_nav.experiments.store import key_text, load_stored, read_stored, save_stored, store_path, without_timing

P = "ncl_nav.experiments.probes"
ONE = ExecutionConfig(workers=1)


def _counted(tmp_path, n=3):
    calls = tmp_path / "calls"
    calls.mkdir(exist_ok=True)
    return calls, [WorkItem(s, f"{P}:count_calls", (s, str(calls))) for s in range(n)]


def _calls(calls: Path, seed: int) -> int:
    return sum(1 for p in calls.iterdir() if p.name.startswith(f"{seed}-"))


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("", "is empty"),
        ('{"key": 1, "res', "is not valid JSON"),
        ("[1, 2]", "is not a stored item"),
        ('{"key": 7, "result": 1}\n', "holds another item's key"),
    ],
)
def test_a_damaged_store_file_is_run_again_counted_as_run_and_named(tmp_path, text, problem):
    calls, items = _counted(tmp_path)
    store = tmp_path / "store"
    run_items(items, ONE, store=store, progress=False)
    bad = store_path(store, 1)
    bad.write_text(text)
    tally = {}
    with pytest.warns(UserWarning, match=f"{bad.name} \\(1\\) {problem}.*running it again"):
        assert run_items(items, ONE, store=store, progress=False, tally=tally) == [0, 1, 2]
    assert tally == {"run": 1, "reused": 2}
    assert [_calls(calls, s) for s in range(3)] == [1, 2, 1]
    assert load_stored(store, 1) == (True, 1)  # replaced by the new result
    assert not list(store.glob("*.lock")) and not list(store.glob("*.tmp"))


def test_a_result_the_sweeps_check_rejects_is_run_again_and_the_check_sees_key_and_result(tmp_path):
    calls, items = _counted(tmp_path)
    store = tmp_path / "store"
    run_items(items, ONE, store=store, progress=False)
    seen = []

    def check(key, result):
        seen.append((key, result))
        return "holds an odd result" if key == 2 else None

    assert read_stored(store, 2, check) == (False, "holds an odd result")
    with pytest.warns(UserWarning, match="holds an odd result; running it again"):
        run_items(items, ONE, store=store, progress=False, check=check)
    assert [_calls(calls, s) for s in range(3)] == [1, 1, 2] and (0, 0) in seen


def test_a_damaged_file_stays_until_its_replacement_is_written(tmp_path):
    store = tmp_path / "store"
    items = [WorkItem(s, f"{P}:fail_on", (s, 1)) for s in range(2)]
    bad = store_path(store, 1)
    bad.parent.mkdir()
    bad.write_text('{"key": 1, "res')
    with pytest.warns(UserWarning, match="not valid JSON"), pytest.raises(SweepError):
        run_items(items, ONE, store=store, progress=False)
    assert bad.read_text() == '{"key": 1, "res'  # the rerun failed: nothing better to put there


def _hold(store: Path, key) -> int:
    """Take an item's lock as another run would (a separate open file: flock excludes it too)."""
    path = store_path(store, key).with_suffix(".lock")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    return fd


def _let_go(store: Path, key, fd: int) -> None:
    store_path(store, key).with_suffix(".lock").unlink()
    os.close(fd)


def test_an_item_another_run_is_computing_is_waited_for_and_reused_not_computed_twice(tmp_path):
    calls, items = _counted(tmp_path)
    store = tmp_path / "store"
    fd = _hold(store, 0)
    released = []

    def other_run_finishes(item, result):
        # The other run stores item 0 and lets go of it while this one computes item 1.
        if item.key == 1 and not released:
            save_stored(store, 0, 0)
            _let_go(store, 0, fd)
            released.append(True)

    tally = {}
    got = run_items(items, ONE, store=store, progress=False, on_result=other_run_finishes, tally=tally)
    assert got == [0, 1, 2] and released
    assert _calls(calls, 0) == 0 and tally == {"run": 2, "reused": 1}
    assert not list(store.glob("*.lock"))


def test_an_item_whose_other_run_stopped_without_storing_it_is_computed_here(tmp_path):
    calls, items = _counted(tmp_path)
    store = tmp_path / "store"
    fd = _hold(store, 0)

    def other_run_gives_up(item, result):
        if item.key == 2:
            _let_go(store, 0, fd)

    tally = {}
    assert run_items(items, ONE, store=store, progress=False, on_result=other_run_gives_up, tally=tally) == [0, 1, 2]
    assert _calls(calls, 0) == 1 and tally == {"run": 3, "reused": 0}


ITEM = """
import os
import time
from pathlib import Path


def slow_count(seed, folder):
    Path(folder, f"{seed}-{os.getpid()}").write_text("")
    time.sleep(0.3)
    return seed
"""

DRIVER = """
import json
import sys

from ncl_nav.experiments.execution import ExecutionConfig, WorkItem, run_items

folder, store = sys.argv[1:]
items = [WorkItem(s, "store_test_item:slow_count", (s, folder)) for s in range(6)]
tally = {}
results = run_items(items, ExecutionConfig(workers=1), store=store, progress=False, tally=tally)
print(json.dumps({"results": results, **tally}))
"""


def test_two_drivers_on_one_store_at_once_compute_each_item_once(tmp_path):
    import subprocess
    import sys

    (tmp_path / "store_test_item.py").write_text(ITEM)
    calls = tmp_path / "calls"
    calls.mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-c", DRIVER, str(calls), str(tmp_path / "store")]
    runs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [json.loads(r.communicate(timeout=120)[0]) for r in runs]
    assert [r.returncode for r in runs] == [0, 0]
    assert all(o["results"] == list(range(6)) for o in outs)
    assert sorted(p.name.split("-")[0] for p in calls.iterdir()) == [str(s) for s in range(6)]  # each once
    assert sum(o["run"] for o in outs) == 6 and sum(o["reused"] for o in outs) == 6


def test_a_failed_item_is_named_by_its_label_with_its_one_line_cause(tmp_path):
    long_key = {"domains": ["x" * 50] * 20, "seed": 2}
    items = [
        WorkItem({"seed": 1}, f"{P}:fail_on", (1, 2), label="first + mask"),
        WorkItem(long_key, f"{P}:fail_on", (2, 2), label="second + lidar"),
    ]
    with pytest.raises(SweepError) as e:
        run_items(items, ONE, store=tmp_path, progress=False)
    text = str(e.value)
    assert text.splitlines()[:2] == [
        "1 of 2 item(s) failed (the others finished):",
        "  second + lidar: ValueError: item 2 fails on purpose",
    ]
    assert "Traceback" in text and "…" not in text  # the key is not printed cut short
    assert e.value.causes == {key_text(long_key): "ValueError: item 2 fails on purpose"}
    assert load_stored(tmp_path, {"seed": 1}) == (True, 1)


# -- the safety benchmark's store -------------------------------------------------------------
def _config(out, **kw):
    from ncl_nav.experiments import safety

    base = dict(perceptions=("oracle",), shields=("mask",), episodes=1, domains="lab", max_steps=8)
    return safety.SafetyConfig(**{**base, **kw}, execution=ONE, out=str(out))


def _damage_result(record):
    record["result"] = {}


def _drop_an_episode(record):
    record["result"]["episodes"] = record["result"]["episodes"][:1]


def _torn(path: Path):
    path.write_text(path.read_text()[:100])


@pytest.mark.parametrize(
    ("damage", "problem"),
    [
        (_torn, "is not valid JSON"),
        (_damage_result, "holds a result without perception"),
        (_drop_an_episode, "holds 1 episodes, its key says 2"),
    ],
)
def test_benchmark_safety_runs_a_damaged_stored_configuration_again_and_says_so(tmp_path, damage, problem):
    from ncl_nav.experiments import safety

    config = _config(tmp_path, episodes=2)
    first = safety.benchmark_safety(config)
    (path,) = (tmp_path / "configs").glob("*.json")
    good = path.read_bytes()
    if damage is _torn:
        damage(path)
    else:
        record = json.loads(good)
        damage(record)
        path.write_text(json.dumps(record))
    with pytest.warns(UserWarning, match=f"{path.name} \\(oracle \\+ mask, policy shipped\\) {problem}"):
        again = safety.benchmark_safety(config)
    prov = again["provenance"]
    assert (prov["configurations_run"], prov["configurations_reused"]) == (1, 0)
    assert "episodes_from" not in prov
    assert without_timing(again["runs"][0]["episodes"]) == without_timing(first["runs"][0]["episodes"])
    stored = json.loads(path.read_bytes())  # the damaged file replaced by the configuration run again
    assert stored["key"] == json.loads(good)["key"] and without_timing(stored["result"]["episodes"]) == without_timing(
        json.loads(good)["result"]["episodes"]
    )


PLUGIN = """
import numpy as np

from ncl_nav.nav.perception import Perception


class LowerHalf(Perception):
    def predict(self, rgb, scan, truth=None):
        mask = np.zeros(rgb.shape[:2], np.uint8)
        mask[rgb.shape[0] // 2 :] = 1
        return mask


class Broken(LowerHalf):
    def predict(self, rgb, scan, truth=None):
        raise RuntimeError("this plug-in's predict fails on purpose")
"""


def test_a_plugin_that_raises_is_named_readably_and_a_rerun_after_the_fix_resumes(tmp_path, monkeypatch):
    from ncl_nav.experiments import safety

    (tmp_path / "plug_store_test.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    config = _config(tmp_path / "out", perceptions=("plug_store_test:LowerHalf", "plug_store_test:Broken"))
    with pytest.raises(SweepError) as e:
        safety.benchmark_safety(config)
    line = str(e.value).splitlines()[1]  # the item by name, then the cause's one line
    assert line.startswith("  plug_store_test:Broken + mask, policy shipped: ") and line.endswith(
        "RuntimeError: this plug-in's predict fails on purpose"
    )
    assert len(list((tmp_path / "out" / "configs").glob("*.json"))) == 1  # the good one is kept
    assert not (tmp_path / "out" / "safety.json").exists()
    # The plug-in fixed: the rerun computes only its configuration.
    (tmp_path / "plug_store_test.py").write_text(PLUGIN.split("class Broken")[0] + "Broken = LowerHalf\n")
    sys.modules.pop("plug_store_test", None)
    importlib.invalidate_caches()
    report = safety.benchmark_safety(config)
    prov = report["provenance"]
    assert (prov["configurations_run"], prov["configurations_reused"]) == (1, 1)
