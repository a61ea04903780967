"""Each Python-API fault of issue 17 tried: what it raises now (type and first line), as a Markdown table.

    .venv/bin/python benchmarks/faults/api.py
"""
import json, shutil, tempfile, warnings
from pathlib import Path
import gymnasium as gym, numpy as np, torch
from safetensors.torch import load_file, save_file
import ncl_nav  # noqa: F401

rows = []
def trial(label, fn):
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            r = fn()
        rows.append((label, "no error", repr(r)[:80]))
    except Exception as e:
        rows.append((label, type(e).__name__, str(e).splitlines()[0][:170] if str(e) else ""))

mk = lambda **kw: gym.make("NCLIndoorNav-v0", config="fast", **kw)
trial("success_radius=nan", lambda: mk(success_radius=float("nan")))
trial("shield_horizon=nan", lambda: mk(shield_horizon=float("nan")))
trial("episodes_per_building=1.5", lambda: mk(episodes_per_building=1.5))
trial("max_episode_steps=inf", lambda: mk(max_episode_steps=float("inf")))
trial("resolution=(80, 60, 3)", lambda: mk(resolution=(80, 60, 3)))
trial("mask_size=(0, 0)", lambda: mk(mask_size=(0, 0)))
trial("scan_bins=0", lambda: mk(scan_bins=0))
trial("config=5", lambda: gym.make("NCLIndoorNav-v0", config=5))
env = mk()
env.reset(seed=0)
trial('reset(options="garbage")', lambda: env.reset(options="garbage"))
trial('reset(options={"domain": None})', lambda: env.reset(options={"domain": None}))
trial("complex action", lambda: env.step(np.array([0.5 + 1j, 0.0])))
trial("NaN action", lambda: env.step(np.array([np.nan, 0.0], np.float32)))
def after_termination():
    e = mk(terminate_on_collision=True, shield="none")
    e.reset(seed=0)
    e.unwrapped._ended = None
    for _ in range(400):
        *_, te, tr, _ = e.step(np.array([1.0, 0.0], np.float32))
        if te:
            return e.step(np.array([1.0, 0.0], np.float32))
    return "never terminated"
trial("step after termination", after_termination)
env.close()
trial("step after close", lambda: env.step(np.zeros(2, np.float32)))
bad = Path(tempfile.mkdtemp()) / "bad.toml"
bad.write_bytes(b'name = "x\xff\xfe"\nextends = "office"\n')
trial("domain file with bad UTF-8", lambda: mk(domains=str(bad)))

from ncl.weights import load, shipped_path
from ncl_nav.nav.perception.learned import LearnedPerception
d = Path(tempfile.mkdtemp())
src = Path(shipped_path("ncl"))
def copy_weights(name, edit):
    w = d / f"{name}.safetensors"
    t = load_file(src)
    t = edit(t) or t
    save_file(t, w, metadata=__import__("safetensors").safe_open(src, "pt").metadata())
    if src.with_suffix(".json").exists():
        shutil.copy(src.with_suffix(".json"), w.with_suffix(".json"))
    return w
def nan_all(t):
    return {k: torch.full_like(v, float("nan")) if v.is_floating_point() else v for k, v in t.items()}
trial("segmenter weights all NaN", lambda: load(str(copy_weights("nan", nan_all))))
trial("segmenter weights: a tensor missing", lambda: load(str(copy_weights("missing", lambda t: dict(list(t.items())[1:])))))
def wrong_shape(t):
    k = next(k for k, v in t.items() if v.dim() == 2)
    t[k] = torch.zeros(t[k].shape[0] + 1, t[k].shape[1])
trial("segmenter weights: a wrong shape", lambda: load(str(copy_weights("shape", wrong_shape))))
trial('LearnedPerception("ncl", weights=<vision file>)', lambda: LearnedPerception("ncl", weights=str(shipped_path("vision"))))

from ncl_nav.rl.policy import load_policy
pol = Path(ncl_nav.__file__).parent / "policies" / "oracle-mask.safetensors"
def policy_copy(name, edit_t=None, edit_meta=None):
    from safetensors import safe_open
    with safe_open(pol, "pt") as f:
        meta = dict(f.metadata())
    t = load_file(pol)
    if edit_t: t = edit_t(t) or t
    if edit_meta: edit_meta(meta)
    w = d / f"policy-{name}.safetensors"
    save_file(t, w, metadata=meta)
    return w
def unknown_field(meta):
    for k, v in meta.items():
        try:
            c = json.loads(v)
        except Exception:
            continue
        if isinstance(c, dict) and ("perception" in c or "shield" in c):
            c["warp_drive"] = True
            meta[k] = json.dumps(c)
            return
trial("policy: unknown config field", lambda: load_policy(str(policy_copy("unknown", edit_meta=unknown_field))))
trial("policy: a tensor missing", lambda: load_policy(str(policy_copy("missing", lambda t: dict(list(t.items())[1:])))))
def pol_shape(t):
    k = next(k for k, v in t.items() if v.dim() == 2)
    t[k] = torch.zeros(t[k].shape[0] + 1, t[k].shape[1])
def act_with(path):
    pol = load_policy(str(path))
    e = mk(sensors=pol.config.sensors) if hasattr(pol.config, "sensors") else mk()
    obs, _ = e.reset(seed=0)
    return pol.act(obs, e.observation_space, e.action_space)
trial("policy: a wrong shape (first act)", lambda: act_with(policy_copy("shape", pol_shape)))
trial("policy: NaN weights", lambda: load_policy(str(policy_copy("nan", nan_all))))
for r in rows:
    print(f"| {r[0]} | {r[1]} | {r[2]} |")
