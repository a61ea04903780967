"""The execution layer: the same results in the items' order on every backend, a store that
resumes, failures that do not stop the rest, and (with Ray installed) a local Ray cluster whose
worker dies once."""

import json
import os

import pytest

from envs.config import ConfigError
from ncl_nav.experiments.execution import ExecutionConfig, SweepError, WorkItem, run_items
from ncl_nav.experiments.store import key_text, load_stored, without_timing

P = "ncl_nav.experiments.probes"


def _items(n=6):
    return [WorkItem({"seed": s}, f"{P}:seeded_draws", (s, 4)) for s in range(n)]


def test_results_come_in_the_items_order_the_same_in_process_and_in_a_pool():
    one = run_items(_items(), ExecutionConfig(workers=1), progress=False)
    pool = run_items(_items(), ExecutionConfig(workers=2), progress=False)
    assert one == pool and len(one) == 6 and one[0] != one[1]
    assert json.dumps(one) == json.dumps(pool)


def test_a_shared_input_is_passed_first_to_every_item():
    items = [WorkItem(s, f"{P}:scaled_draws", (s, 2)) for s in range(3)]
    got = run_items(items, ExecutionConfig(workers=2), shared={"scale": 10.0}, progress=False)
    plain = run_items(_items(3), ExecutionConfig(workers=1), progress=False)
    assert [[round(v / 10.0, 9) for v in g] for g in got] == [[round(v, 9) for v in p[:2]] for p in plain]


def test_the_store_keeps_finished_items_and_a_rerun_skips_them(tmp_path):
    calls = tmp_path / "calls"
    calls.mkdir()
    items = [WorkItem({"seed": s}, f"{P}:count_calls", (s, str(calls))) for s in range(4)]
    first = run_items(items, ExecutionConfig(workers=1), store=tmp_path / "store", progress=False)
    assert first == [0, 1, 2, 3] and len(list(calls.iterdir())) == 4
    assert load_stored(tmp_path / "store", {"seed": 2}) == (True, 2)
    again = run_items(items, ExecutionConfig(workers=2), store=tmp_path / "store", progress=False)
    assert again == first and len(list(calls.iterdir())) == 4  # nothing recomputed


def test_an_interrupted_driver_resumes_without_recomputing_finished_items(tmp_path):
    # The first run dies (here: an item fails) after some items are stored; the rerun computes only
    # what is missing.
    calls = tmp_path / "calls"
    calls.mkdir()
    store = tmp_path / "store"
    items = [WorkItem(s, f"{P}:count_calls", (s, str(calls))) for s in range(3)]
    run_items(items[:2], ExecutionConfig(workers=1), store=store, progress=False)
    assert run_items(items, ExecutionConfig(workers=1), store=store, progress=False) == [0, 1, 2]
    assert len(list(calls.iterdir())) == 3
    # A torn store file (a driver killed mid-write) is rerun, not trusted.
    torn = next(store.glob("*.json"))
    torn.write_text('{"key": ')
    with pytest.warns(UserWarning, match=f"{torn.name} .* is not valid JSON"):
        assert run_items(items, ExecutionConfig(workers=1), store=store, progress=False) == [0, 1, 2]
    assert len(list(calls.iterdir())) == 4


def test_a_failing_item_is_reported_with_its_key_and_traceback_and_the_rest_finish(tmp_path):
    items = [WorkItem({"seed": s}, f"{P}:fail_on", (s, 2)) for s in range(4)]
    with pytest.raises(SweepError) as e:
        run_items(items, ExecutionConfig(workers=2), store=tmp_path, progress=False)
    assert list(e.value.failures) == [key_text({"seed": 2})]
    assert "item 2 fails on purpose" in e.value.failures[key_text({"seed": 2})] and "Traceback" in str(e.value)
    assert [load_stored(tmp_path, {"seed": s})[0] for s in range(4)] == [True, True, False, True]


def test_a_pool_worker_that_dies_fails_its_item_and_the_later_ones_get_a_new_pool(tmp_path):
    marker = tmp_path / "died"
    # The later items wait for the death (a worker's start-up time would otherwise decide which
    # items are in flight when it dies).
    items = [WorkItem(0, f"{P}:die_once", (0, str(marker)))] + [
        WorkItem(s, f"{P}:square_after", (s, str(marker))) for s in range(1, 6)
    ]
    with pytest.raises(SweepError) as e:
        run_items(items, ExecutionConfig(workers=2), store=tmp_path / "store", progress=False)
    assert marker.exists() and "BrokenProcessPool" in e.value.causes[key_text(0)]
    # The pool may notice the death only at its next event (CPython's), so item 1, and item 2 sent
    # in that moment, may go down with it; the items after that run on a new pool.
    assert set(e.value.failures) <= {key_text(s) for s in range(3)}
    assert [load_stored(tmp_path / "store", s) for s in range(3, 6)] == [(True, s * s) for s in range(3, 6)]


def test_bad_input_inside_items_stays_a_one_line_error(tmp_path):
    items = [WorkItem(s, f"{P}:bad_input", (s,)) for s in range(3)]
    for config in (ExecutionConfig(workers=1), ExecutionConfig(workers=2)):
        with pytest.raises(ConfigError, match=r"^seed = 0 is not a seed this probe takes \(and 2 more items\)$"):
            run_items(items, config, progress=False)


def test_running_in_process_leaves_the_drivers_torch_threads_alone():
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        run_items(_items(1), ExecutionConfig(workers=1), progress=False)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(threads)


def test_bad_sweeps_and_configs_are_one_line_errors():
    with pytest.raises(ConfigError, match="appears twice"):
        run_items([WorkItem(1, f"{P}:fail_on", (1, 0)), WorkItem(1, f"{P}:fail_on", (1, 0))], progress=False)
    with pytest.raises(ConfigError, match="backend"):
        ExecutionConfig(backend="slurm")
    with pytest.raises(ConfigError, match="workers"):
        ExecutionConfig(workers=0)
    with pytest.raises(ConfigError, match="needs backend = 'ray'"):
        ExecutionConfig(address="auto")
    with pytest.raises(ConfigError, match="module:function"):
        run_items([WorkItem(1, "nocolon", ())], progress=False)


def test_without_ray_the_ray_backend_says_how_to_install_it(monkeypatch):
    import builtins

    real = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("No module named 'ray'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(ConfigError, match=r"pip install -e '\.\[ray\]'"):
        run_items(_items(2), ExecutionConfig(backend="ray"), progress=False)


# -- Ray: one local cluster for the module, shut down after ------------------------------------
@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    address = os.environ.pop("RAY_ADDRESS", None)
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()
    if address is not None:
        os.environ["RAY_ADDRESS"] = address


def test_ray_gives_the_same_results_as_the_local_backend(ray_cluster):
    local = run_items(_items(), ExecutionConfig(workers=1), progress=False)
    on_ray = run_items(_items(), ExecutionConfig(backend="ray", workers=2), progress=False)
    assert json.dumps(on_ray) == json.dumps(local)
    shared = run_items(
        [WorkItem(s, f"{P}:scaled_draws", (s, 4)) for s in range(6)],
        ExecutionConfig(backend="ray"),
        shared={"scale": 1.0},
        progress=False,
    )
    assert json.dumps(shared) == json.dumps(local)


def test_a_ray_worker_that_dies_is_retried_and_the_item_is_neither_lost_nor_duplicated(ray_cluster, tmp_path):
    marker = tmp_path / "died"
    items = [WorkItem(s, f"{P}:die_once", (s, str(marker))) for s in range(3)]
    got = run_items(items, ExecutionConfig(backend="ray", max_retries=2), store=tmp_path / "store", progress=False)
    assert marker.exists()  # one worker really died
    assert got == [1000, 1001, 1002]
    assert len(list((tmp_path / "store").glob("*.json"))) == 3


def test_a_ray_worker_that_dies_beyond_its_retries_is_a_reported_failure(ray_cluster, tmp_path):
    marker = tmp_path / "died"
    items = [WorkItem(0, f"{P}:die_once", (0, str(marker))), WorkItem(1, f"{P}:fail_on", (1, 5))]
    with pytest.raises(SweepError) as e:
        run_items(items, ExecutionConfig(backend="ray", max_retries=0), store=tmp_path / "s", progress=False)
    assert list(e.value.failures) == [key_text(0)]
    assert load_stored(tmp_path / "s", 1) == (True, 1)


def test_benchmark_safety_on_ray_writes_the_same_report_as_on_the_local_pool(ray_cluster, tmp_path):
    from ncl_nav.experiments import safety

    def run(backend, out):
        config = safety.SafetyConfig(
            perceptions=("oracle",),
            shields=("mask", "lidar"),
            episodes=2,
            domains="lab",
            max_steps=8,
            execution=ExecutionConfig(backend=backend, workers=2),
            out=str(tmp_path / out),
        )
        safety.benchmark_safety(config)
        return json.loads((tmp_path / out / "safety.json").read_text())

    local, on_ray = run("local", "local"), run("ray", "ray")
    assert json.dumps(without_timing(on_ray), sort_keys=True) == json.dumps(without_timing(local), sort_keys=True)
    assert [r["shield"] for r in on_ray["runs"]] == ["mask", "lidar"]


def test_dataset_generate_on_ray_writes_the_same_bytes_as_locally(ray_cluster, tiny_dataset, tmp_path):
    from envs.dataset import DatasetConfig
    from ncl_nav.experiments.datasets import GenerateRun, generate_dataset

    config = DatasetConfig(domains="office,lab", samples=60, resolution=(64, 48), seed=7, samples_per_shard=15)
    out = tmp_path / "ray"
    summary = generate_dataset(GenerateRun(dataset=config, out=str(out), quiet=True, execution=ExecutionConfig("ray")))
    assert summary["shards"] == 4
    here, _ = tiny_dataset  # the conftest's dataset: the same config, generated in one process
    local = sorted(p.name for p in here.iterdir())
    assert sorted(p.name for p in out.iterdir()) == local
    for name in local:
        assert (out / name).read_bytes() == (here / name).read_bytes(), name


def _fss_eval(tiny_dataset, wdir, out, backend, workers):
    from ncl.adapt import AdaptConfig
    from ncl.evaluate import EvalConfig
    from ncl_nav.experiments.fss import FssEval, fss_eval

    run = FssEval(
        methods=("ncl", "vision"),
        data=str(tiny_dataset[0]),
        weights=str(wdir),
        threads=1,
        quiet=True,
        eval=EvalConfig(
            shots=(1, 2), seeds=2, episodes_per_domain=1, queries=3, min_gap=2, adapt=AdaptConfig(epochs=2)
        ),
        execution=ExecutionConfig(backend=backend, workers=workers),
        out=str(out),
    )
    return fss_eval(run)


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory):
    import torch

    from ncl.models import build_model
    from ncl.weights import save

    wdir = tmp_path_factory.mktemp("weights")
    toy = dict(width=64, height=48, channels=8, depth_dim=8, row_dim=4, heads=2, grid=2, hidden=8)
    for i, m in enumerate(("ncl", "vision")):
        torch.manual_seed(i)
        save(build_model(m, **toy), wdir / f"{m}.safetensors")
    return wdir


def test_fss_eval_on_ray_writes_the_same_report_as_locally_and_resumes_from_its_cells(
    ray_cluster, tiny_dataset, tiny_weights, tmp_path
):
    here = _fss_eval(tiny_dataset, tiny_weights, tmp_path / "one", "local", 1)  # in process, one thread
    on_ray = _fss_eval(tiny_dataset, tiny_weights, tmp_path / "ray", "ray", 2)
    same = [json.dumps(without_timing(r), sort_keys=True, default=str) for r in (here, on_ray)]
    assert same[0] == same[1]
    assert len(list((tmp_path / "ray" / "cells").glob("*.json"))) == 4  # 2 methods × 2 seeds
    a, b = here["results"]["ncl"][1]["per_seed_miou"]
    assert a != b  # the seeds' episodes differ: the comparison is not between two empty reports
    # A rerun reads every cell back (an item that ran would have to load a model: break that).
    import ncl_nav.experiments.fss as fss

    def no_eval(*a, **k):
        raise AssertionError("a stored cell was recomputed")

    orig = fss.eval_cell
    try:
        fss.eval_cell = no_eval
        again = _fss_eval(tiny_dataset, tiny_weights, tmp_path / "ray", "local", 1)
    finally:
        fss.eval_cell = orig
    assert json.dumps(without_timing(again), sort_keys=True, default=str) == same[1]


# -- the driver's signals: `benchmark safety --workers 2` in a subprocess -------------------------
SIGNAL_PLUGIN = '''
import os
import time
from pathlib import Path

import numpy as np

from ncl_nav.nav.perception import Perception


class Fast(Perception):
    def predict(self, rgb, scan, truth=None):
        mask = np.zeros(rgb.shape[:2], np.uint8)
        mask[rgb.shape[0] // 2 :] = 1
        return mask


class Slow(Fast):
    """Says it has started, then runs until its process is stopped."""

    def predict(self, rgb, scan, truth=None):
        Path(os.environ["SIGNAL_TEST_MARKS"], f"slow-{os.getpid()}").write_text("")
        time.sleep(600)
        return super().predict(rgb, scan, truth)
'''

linux_only = pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="finds a driver's workers through /proc")


def _children(pid: int) -> list[int]:
    kids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    stat = f.read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(d))
    return kids


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has exited
    except OSError:
        return False


def _wait_for(condition, timeout: float = 120.0) -> bool:
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.2)
    return condition()


def _start_sweep(tmp_path, perceptions: str, shields: str):
    import subprocess
    import sys

    (tmp_path / "signal_plugin.py").write_text(SIGNAL_PLUGIN)
    marks = tmp_path / "marks"
    marks.mkdir()
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]),
        "SIGNAL_TEST_MARKS": str(marks),
    }
    cmd = [sys.executable, "-m", "ncl_nav.cli", "benchmark", "safety", "--perceptions", perceptions]
    cmd += ["--shields", shields, "--episodes", "1", "--domains", "lab", "--max-steps", "8", "--workers", "2"]
    cmd += ["--out", str(tmp_path / "out")]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, marks


def _stop_all(proc, pids) -> None:
    import signal

    for pid in [proc.pid, *pids]:
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)
    proc.communicate()


@linux_only
@pytest.mark.slow
def test_a_killed_driver_takes_its_workers_and_resource_tracker_with_it(tmp_path):
    import signal

    proc, marks = _start_sweep(tmp_path, "signal_plugin:Slow", "mask,lidar")
    kids = []
    try:
        assert _wait_for(lambda: len(list(marks.iterdir())) == 2), "the workers never started their items"
        kids = _children(proc.pid)
        assert len(kids) >= 3  # two workers and the resource tracker
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        assert _wait_for(lambda: not any(_alive(k) for k in kids), 60), [k for k in kids if _alive(k)]
    finally:
        _stop_all(proc, kids)


@linux_only
@pytest.mark.slow
@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_a_stopped_driver_keeps_its_finished_configuration_and_stops_its_workers(tmp_path, monkeypatch, signame):
    import signal

    from ncl_nav.experiments import safety

    proc, marks = _start_sweep(tmp_path, "signal_plugin:Fast,signal_plugin:Slow", "mask")
    configs = tmp_path / "out" / "configs"
    kids = []
    try:
        assert _wait_for(lambda: len(list(configs.glob("*.json"))) == 1 and any(marks.iterdir()))
        kids = _children(proc.pid)
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=120)
        code, word = (143, "terminated") if signame == "SIGTERM" else (130, "interrupted")
        assert proc.returncode == code and f"ncl-nav: {word}" in err, err
        assert _wait_for(lambda: not any(_alive(k) for k in kids), 60), [k for k in kids if _alive(k)]
        assert "leaked" not in err and not list(configs.glob("*.lock"))
    finally:
        _stop_all(proc, kids)
    assert len(list(configs.glob("*.json"))) == 1
    # A rerun takes the finished configuration from the store.
    monkeypatch.syspath_prepend(str(tmp_path))
    config = safety.SafetyConfig(
        perceptions=("signal_plugin:Fast",),
        shields=("mask",),
        episodes=1,
        domains="lab",
        max_steps=8,
        execution=ExecutionConfig(workers=1),
        out=str(tmp_path / "out"),
    )
    prov = safety.benchmark_safety(config)["provenance"]
    assert (prov["configurations_run"], prov["configurations_reused"]) == (0, 1)
