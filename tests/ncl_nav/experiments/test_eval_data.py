"""Where ``fss eval`` finds its data: a cached on-demand set is reused for any subset of its domains."""

from __future__ import annotations

import json

from envs.config import to_dict
from envs.domains import resolve_domains
from ncl_nav.experiments import fss


def _domain_file(tmp_path, name, extends):
    path = tmp_path / f"{name}.toml"
    path.write_text(f'name = "{name}"\nextends = "{extends}"\n\n[layout]\nwidth = [12.0, 13.0]\n')
    return path


def test_a_cached_set_serves_a_subset_of_its_domains_and_not_an_edited_one(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    a, b = _domain_file(tmp_path, "wing_a", "lab"), _domain_file(tmp_path, "wing_b", "lobby")
    specs = [{k: v for k, v in to_dict(d).items() if k != "source"} for d in resolve_domains(f"{a},{b}")]
    cached = tmp_path / "runs" / "fss" / fss.STANDARD_DATA["novel"]["sensors"] / "eval-0123456789"
    cached.mkdir(parents=True)
    record = {
        "domain_specs": specs,
        "domains": ["wing_a", "wing_b"],
        "sensors": fss.STANDARD_DATA["novel"]["sensors"],
        "samples": 2 * fss.EVAL_FRAMES_PER_DOMAIN,
        "samples_per_shard": fss.STANDARD_DATA["novel"]["samples_per_shard"],
    }
    (cached / "manifest.json").write_text(json.dumps({"status": "complete", "config": record}))
    generated = []
    monkeypatch.setattr(fss, "generate_data", lambda *args, **kw: generated.append(args))
    root, names = fss.eval_data(str(b))
    assert root == cached.relative_to(tmp_path) and names == ["wing_b"] and not generated
    b.write_text('name = "wing_b"\nextends = "lobby"\n\n[layout]\nwidth = [15.0, 16.0]\n')  # edited: new frames
    root, names = fss.eval_data(str(b), workers=3)
    assert root != cached.relative_to(tmp_path) and len(generated) == 1 and generated[0][-1] == 3


def test_a_standard_set_of_an_older_generator_is_used_but_named(tmp_path, monkeypatch, capsys):
    from envs.dataset import GENERATOR_VERSION

    for version, noted in (("1.0", True), (GENERATOR_VERSION, False)):
        (tmp_path / "manifest.json").write_text(json.dumps({"config": {"generator_version": version}}))
        monkeypatch.setitem(fss.STANDARD_DATA, "base", {**fss.STANDARD_DATA["base"], "out": str(tmp_path)})
        assert fss.standard_data("base") == tmp_path  # reused, not regenerated
        err = capsys.readouterr().err
        assert (f"generator {version}, this is {GENERATOR_VERSION}" in err) is noted, err
