"""The downstream safety experiments: evaluate one configuration, or the whole matrix.

:func:`evaluate` runs a trained policy with a given perception and shield through a fixed
episode plan (:func:`ncl_nav.experiments.episodes.episode_plan`). :func:`safety_matrix` runs
every perception × shield pair on the *same* plan — same seeds, buildings, starts and goals —
in worker processes, and writes a Markdown table, JSON and a bar plot of collision rates.

Protocol (a) deploys one policy (trained with oracle masks) with each perception swapped
in, which isolates the segmenter; protocol (b) gives each perception its own policy,
trained with that perception in the loop (``own_policies=("ncl=path", ...)``).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from envs.config import ConfigError, check_bounds
from envs.domains import Domain, resolve_domains
from envs.sensor_presets import SENSOR_PRESETS
from ncl_nav import MAX_EPISODE_STEPS
from ncl_nav.experiments.episodes import episode_plan, run_episodes, suite_plan
from ncl_nav.experiments.execution import ExecutionConfig, WorkItem, run_items
from ncl_nav.experiments.gauntlet import load_suite
from ncl_nav.experiments.goals import goal_checks
from ncl_nav.experiments.provenance import file_sha256, run_record
from ncl_nav.experiments.reports import write_report
from ncl_nav.experiments.stats import paired_tests, summarise
from ncl_nav.experiments.store import key_text
from ncl_nav.nav.perception import perception_help, resolve_perception
from ncl_nav.nav.shield import SHIELD_MODES
from ncl_nav.rl.policy import RANDOM, resolve_policy

#: The perceptions the safety matrix compares by default.
DEFAULT_PERCEPTIONS = ("ncl", "vision", "panet", "oracle")
_DOMAINS_HELP = "names, groups (base, novel, all), .toml/.json domain files or randomized[:N[:SEED]], comma-separated"


@dataclass(frozen=True, kw_only=True)
class EvaluateConfig:
    """``ncl-nav evaluate``: success, SPL and collision rates of a policy with one perception + shield."""

    policy: str | None = field(
        default=None, metadata={"help": "policy.safetensors or run folder (default: the shipped policy), or random"}
    )
    perception: str = field(default="ncl", metadata={"help": perception_help})
    shield: str = field(default="mask", metadata={"choices": SHIELD_MODES, "help": "safety shield"})
    episodes: int = field(default=200, metadata={"min": 1, "help": "episodes"})
    domains: str = field(default="novel", metadata={"help": _DOMAINS_HELP})
    seed: int = field(default=0, metadata={"min": 0, "help": "first episode seed"})
    threads: int = field(default=2, metadata={"min": 1, "help": "torch CPU threads"})
    max_steps: int = field(default=MAX_EPISODE_STEPS, metadata={"min": 1, "help": "episode step limit"})
    env_config: str | None = field(
        default=None, metadata={"help": "env preset (default: the one the policy was trained on)"}
    )
    sensors: str | None = field(
        default=None,
        metadata={
            "choices": tuple(SENSOR_PRESETS),
            "help": "sensor preset (default: the one the policy was trained on)",
        },
    )
    out: str | None = field(default=None, metadata={"help": "write the summary and per-episode records as JSON"})

    def __post_init__(self):
        check_bounds(self)  # the shield's choices too
        resolve_perception(self.perception)  # bad names fail before the policy loads
        resolve_domains(self.domains)


def evaluate_policy(
    policy: str | Path | None,
    perception,
    shield: str,
    episodes: int,
    domains: str | Sequence[Domain],
    seed: int,
    threads: int = 1,
    max_steps: int = MAX_EPISODE_STEPS,
    env_config: str | None = None,
    sensors: str | None = None,
    suite: dict | None = None,
    progress: bool = False,
) -> dict:
    """Summary + per-episode records of one (policy, perception, shield) configuration.

    ``suite`` (a loaded episode suite) replaces ``episodes``/``domains`` with its fixed episodes.
    ``env_config`` and ``sensors`` default to the ones the policy was trained on."""
    import gymnasium as gym
    import torch

    import ncl_nav  # noqa: F401
    from ncl_nav.rl.policy import load_policy

    torch.set_num_threads(threads)
    pol = load_policy(policy, seed)
    path = pol.path
    if suite is not None:
        plan = suite_plan(suite, seed)
        resolved = tuple(resolve_domains(",".join(dict.fromkeys(str(ep["domain"]) for _, ep in plan))))
    else:
        resolved = tuple(resolve_domains(domains))
        plan = episode_plan(resolved, episodes, seed)
    spec = resolve_perception(perception)
    sensors = sensors or pol.config.sensors
    env = gym.make(
        "NCLIndoorNav-v0",
        config=env_config or pol.config.env_config,
        perception=spec,
        shield=shield,
        domains=resolved,
        sensors=sensors,
        max_episode_steps=max_steps,
    )
    name = perception if isinstance(perception, str) else spec.name
    bar = _progress_bar(len(plan), f"{name} + {shield}") if progress else None
    t0 = time.perf_counter()
    try:
        obs_space, act_space = env.observation_space, env.action_space
        records = run_episodes(
            env, lambda o: pol.act(o, obs_space, act_space), plan, progress=bar.record if bar else None, begin=pol.reset
        )
    finally:
        env.close()
        if bar:
            bar.close()
    return {
        "perception": name,
        "shield": shield,
        "sensors": sensors,
        "policy": str(path),
        "summary": summarise(records),
        "episodes": records,
        # Who ran this configuration: a report may take it from a store that an earlier run filled.
        "provenance": {
            **{k: v for k, v in run_record().items() if k != "command"},
            "seconds": time.perf_counter() - t0,
        },
    }


class _progress_bar:
    """A tqdm bar over episodes that shows the running figures."""

    def __init__(self, total: int, desc: str):
        from tqdm import tqdm

        self.bar, self.records = tqdm(total=total, desc=desc, unit="ep", leave=False), []

    def record(self, r: dict) -> None:
        self.records.append(r)
        n = len(self.records)
        met = sum(x["leg_encounters"]["chair_leg"] for x in self.records)
        hit = sum(x["leg_contacts"]["chair_leg"] for x in self.records)
        self.bar.set_postfix(
            success=f"{100 * sum(x['success'] for x in self.records) / n:.0f}%",
            safe=f"{100 * sum(x['safe_success'] for x in self.records) / n:.0f}%",
            leg=f"{hit}/{met}",
            refresh=False,
        )
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def evaluate(config: EvaluateConfig) -> dict:
    """Run :class:`EvaluateConfig`; writes ``config.out`` (JSON) if set; returns the result."""

    resolve_policy(config.policy)  # a missing file fails before any world is built
    t0 = time.perf_counter()
    result = evaluate_policy(
        config.policy,
        config.perception,
        config.shield,
        config.episodes,
        config.domains,
        config.seed,
        config.threads,
        config.max_steps,
        config.env_config,
        config.sensors,
    )
    result["seconds"] = time.perf_counter() - t0
    if config.out:
        Path(config.out).parent.mkdir(parents=True, exist_ok=True)
        Path(config.out).write_text(json.dumps(result, indent=2) + "\n")
    return result


#: Bumped when the benchmark's behaviour changes, so that stored configurations of an older
#: benchmark are not reused (2: costmap shield, calibrated lidar mount, leg encounters).
# 3: timed_out, frozen, first_contact; 4: the shield sweeps the collision envelope with latency;
# 5: no closing in inside the margin, reverse only onto known floor; 6: the fallback is the
# admissible command nearest the policy's, the waypoint replans when stuck. (7 is skipped: stores
# keyed 7 hold results of a seen_over=1.5 shield, briefly the default.) 8: the base controller's
# anti-windup and speed governor (top speed 1.0 m/s, was 1.15), movable chairs, stools and boxes.
# 9: a domain's support building is seeded by its name, not by how many domains came before
# (only perceptions that adapt change: oracle, none and rule-based rows of 8 stand under 9).
# 10: the shield caps the speed near obstacles (slow_zone) and turns to look behind before a refused reverse.
# 11: a stuck robot backs up (Shield.recover) before the waypoint is replanned (bc23a93 alone: its
# back-up counted toward being stuck again; no result was published under 11). 12: the back-up does
# not count toward being stuck, the blind crawl has a budget, a slowed command is checked again.
# 13: the sweep carries the robot's sideways slide, the slow zone looks 0.5 s along the sweep, and
# boxes seen over are marked up to 0.3 m beyond their lower edge (seen_over, off before).
# 14: a seeded fixed episode (a suite's) starts in a new simulator, not after the episode before it
# in the same building, and the random policy draws each episode's actions from its seed: an
# episode is the same wherever it falls in a plan (only suites and the random policy change).
RESULTS_VERSION = 14


#: What a stored configuration's result must hold to be reused, and each of its episodes.
RESULT_FIELDS = ("perception", "shield", "sensors", "policy", "summary", "episodes")
EPISODE_FIELDS = ("seed", "domain", "success", "collision", "path_length", "spl", "interventions", "steps")


def stored_problem(key: dict, result: object) -> str | None:
    """Why a configuration's stored ``result`` cannot be reused under ``key`` (None: it can): not a
    result of :func:`evaluate_policy`, another shield's, or fewer (or more) episodes than the key
    asks for."""
    if not isinstance(result, dict):
        return "holds a result that is not a JSON object"
    missing = [f for f in RESULT_FIELDS if f not in result]
    if missing:
        return f"holds a result without {', '.join(missing)}"
    if result["shield"] != key.get("shield"):
        return f"holds shield {result['shield']!r}'s result, its key says {key.get('shield')!r}"
    asked = key.get("episodes")
    want = len(asked) if isinstance(asked, list) else asked
    episodes = result["episodes"]
    if not isinstance(episodes, list) or len(episodes) != want:
        n = len(episodes) if isinstance(episodes, list) else "no list of"
        return f"holds {n} episodes, its key says {want}"
    for j, ep in enumerate(episodes):
        lacks = [f for f in EPISODE_FIELDS if not isinstance(ep, dict) or f not in ep]
        if lacks:
            return f"holds episode {j} without {', '.join(lacks)}"
    return None


def policy_identity(spec: str | Path | None) -> str:
    """What the result store keys a policy by: its file's sha256, or ``random``."""
    return RANDOM if spec is not None and str(spec) == RANDOM else file_sha256(resolve_policy(spec))


def _perception_key(name: str) -> str:
    """A perception's identity for the resume store: its weights' sha256 where it has weights
    (a .safetensors path, or a method's shipped file), else its name."""
    from ncl.weights import shipped_path

    path = Path(name)
    if path.suffix == ".safetensors" and path.is_file():
        return file_sha256(path)
    ship = shipped_path(name)  # none for oracle, none, a plug-in path: the name is the identity
    return file_sha256(ship) if ship.is_file() else name


def safety_matrix(
    policies: Mapping[str, str | Path | None], perceptions: Sequence[str] = DEFAULT_PERCEPTIONS, *args, **kwargs
) -> dict:
    """Every perception × shield on the same episodes. ``policies`` maps a perception to its
    policy (protocol b) or has the key ``"*"`` for one policy for all (protocol a); the other
    arguments are :func:`safety_matrices`' (shields, episodes, domains, seed, execution,
    max_steps, sensors, suite, resume_dir, progress): ``sensors`` defaults to each policy's own;
    ``suite`` runs a fixed episode suite instead of ``episodes`` drawn from ``domains``. Each
    configuration is one work item of ``execution``'s backend
    (:mod:`~ncl_nav.experiments.execution`: a process pool or Ray); with ``resume_dir`` each
    finished one is stored there and reused by a rerun with the same settings (policy file,
    episodes, limits), unless what is stored fails :func:`stored_problem` (it is then run again)."""
    (report,) = safety_matrices([(policies, perceptions)], *args, **kwargs)
    return report


def safety_matrices(
    specs: Sequence[tuple[Mapping[str, str | Path | None], Sequence[str]]],
    shields: Sequence[str] = SHIELD_MODES,
    episodes: int = 200,
    domains="novel",
    seed: int = 0,
    execution: ExecutionConfig | None = None,
    max_steps: int = MAX_EPISODE_STEPS,
    sensors: str | None = None,
    suite: dict | None = None,
    resume_dir: str | Path | None = None,
    progress: bool = False,
    tally: dict[str, int] | None = None,
) -> list[dict]:
    """:func:`safety_matrix` of each ``(policies, perceptions)`` of ``specs`` (e.g. one per
    training seed) with every configuration of all of them in one sweep, so the workers stay busy
    across the specs; one report per spec. ``tally``, where given, gets how many configurations
    were ``run`` and how many ``reused`` from ``resume_dir`` (:func:`run_items`')."""
    resolved = tuple(resolve_domains(domains)) if suite is None else ()
    items, orders = [], []
    for policies, perceptions in specs:
        order = []
        for p in perceptions:
            pol = policies.get(p, policies.get("*"))
            for s in shields:
                key = {
                    "version": RESULTS_VERSION,
                    "policy": policy_identity(pol),
                    "perception": p,
                    "perception_weights": _perception_key(p),
                    "shield": s,
                    "episodes": suite["episodes"] if suite else episodes,
                    "domains": [dataclasses.asdict(d) for d in resolved],
                    "seed": seed,
                    "max_steps": max_steps,
                    "sensors": sensors,
                }
                key = json.loads(json.dumps(key, default=str))
                # Files by absolute path: a Ray worker's working directory is not the driver's.
                pol_arg = str(Path(pol).resolve()) if pol and Path(str(pol)).is_file() else pol
                p_arg = str(Path(p).resolve()) if Path(p).suffix == ".safetensors" and Path(p).is_file() else p
                args = (pol_arg, p_arg, s, episodes, resolved, seed, 1, max_steps, None, sensors)
                label = f"{p} + {s}, policy {pol or 'shipped'}"
                fn = "ncl_nav.experiments.safety:evaluate_policy"
                items.append(WorkItem(key, fn, (*args, suite, progress), label=label))
                order.append((p, s))
        orders.append(order)
    # A configuration two specs share (a seed's policy in both protocols) runs once.
    unique = list({key_text(it.key): it for it in items}.values())
    done = run_items(
        unique,
        execution,
        store=resume_dir,
        desc="configurations",
        progress=progress and len(unique) > 1,
        check=stored_problem,
        tally=tally,
    )
    by_key = {key_text(it.key): r for it, r in zip(unique, done)}
    outs = [by_key[key_text(it.key)] for it in items]
    if suite is not None:
        label = suite.get("suite", "suite")
    else:
        label = domains if isinstance(domains, str) else ",".join(d.name for d in resolved)
    reports, at = [], 0
    for (_, perceptions), order in zip(specs, orders):
        # The episodes are the result; the figures follow the current statistics code.
        results = {k: {**r, "summary": summarise(r["episodes"])} for k, r in zip(order, outs[at : at + len(order)])}
        at += len(order)
        report = {
            "episodes": len(suite["episodes"]) if suite else episodes,
            "domains": label,
            "suite": None if suite is None else {k: suite.get(k) for k in ("suite", "version", "command")},
            "seed": seed,
            "max_steps": max_steps,
            "sensors": sensors or "each policy's own",
            "runs": [results[(p, s)] for p in perceptions for s in shields],
        }
        add_breakdowns(report)
        reports.append(report)
    return reports


def add_breakdowns(report: dict) -> None:
    """Per-domain and per-tier summaries of every run, and the paired tests between perceptions
    on each shield (same episodes, so pairwise)."""
    for r in report["runs"]:
        add_strata(r)
    paired = []
    if all("safe_success" in e for r in report["runs"] for e in r["episodes"]):
        for shield in dict.fromkeys(r["shield"] for r in report["runs"]):
            same = [r for r in report["runs"] if r["shield"] == shield]
            for i, a in enumerate(same):
                for b in same[i + 1 :]:
                    if [(e["seed"], e["domain"]) for e in a["episodes"]] != [
                        (e["seed"], e["domain"]) for e in b["episodes"]
                    ]:
                        continue
                    test = paired_tests(a["episodes"], b["episodes"])
                    paired.append({"shield": shield, "a": a["perception"], "b": b["perception"], **test})
    report["paired"] = paired
    report["goals"] = goal_checks(paired)


def add_strata(run: dict) -> None:
    """A run's per-domain (``by_domain``) and, for a suite with tiers, per-tier (``by_tier``) summaries."""
    eps = run["episodes"]
    run["by_domain"] = {
        d: summarise([e for e in eps if e["domain"] == d]) for d in dict.fromkeys(e["domain"] for e in eps)
    }
    tiers = [e.get("tier") for e in eps]
    if any(tiers):
        run["by_tier"] = {t: summarise([e for e in eps if e.get("tier") == t]) for t in dict.fromkeys(tiers)}


def check_sweep_names(perceptions: Sequence[str], shields: Sequence[str]) -> None:
    """A sweep's perceptions and shields: at least one each, none named twice (a name twice would
    run, and count, one configuration twice)."""
    if not shields:
        raise ConfigError(f"shields must name at least one of: {', '.join(SHIELD_MODES)}")
    if not perceptions:
        raise ConfigError(f"perceptions must name at least one; {perception_help()}")
    for name, values in (("perceptions", perceptions), ("shields", shields)):
        if len(set(values)) != len(values):
            raise ConfigError(f"{name} = {','.join(values)} names one twice")


def parse_own_policies(items) -> list[tuple[str, str]]:
    """(perception, policy path) of each ``PERCEPTION=PATH`` item of ``--own-policies``."""
    pairs = []
    for item in items:
        name, _, path = item.partition("=")
        if not path:
            raise ConfigError(f"--own-policies item {item!r} must be PERCEPTION=PATH")
        pairs.append((name, path))
    return pairs


@dataclass(frozen=True, kw_only=True)
class SafetyConfig:
    """``ncl-nav benchmark safety``: perception × shield on the same episodes → table, JSON, bar plot."""

    policy: str | None = field(
        default=None,
        metadata={
            "help": "the policy for all perceptions (protocol a; default: shipped; random: held random actions, "
            "the shield-soundness adversary)"
        },
    )
    own_policies: tuple[str, ...] = field(
        default=(), metadata={"help": "protocol b: PERCEPTION=PATH,... (the others use --policy)"}
    )
    perceptions: tuple[str, ...] = field(default=DEFAULT_PERCEPTIONS, metadata={"help": perception_help})
    shields: tuple[str, ...] = field(
        default=SHIELD_MODES,
        metadata={"choices": SHIELD_MODES, "help": f"shield modes, comma-separated: {', '.join(SHIELD_MODES)}"},
    )
    episodes: int = field(default=200, metadata={"min": 1, "help": "episodes per configuration"})
    domains: str = field(default="novel", metadata={"help": _DOMAINS_HELP})
    seed: int = field(default=0, metadata={"min": 0, "help": "first episode seed"})
    execution: ExecutionConfig = field(
        default_factory=ExecutionConfig,
        metadata={"nested": {"help": {"workers": "configurations run at a time (local processes or Ray CPUs)"}}},
    )
    max_steps: int = field(default=MAX_EPISODE_STEPS, metadata={"min": 1, "help": "episode step limit"})
    sensors: str | None = field(
        default=None,
        metadata={
            "choices": tuple(SENSOR_PRESETS),
            "help": "sensor preset (default: the one the policy was trained on)",
        },
    )
    suite: str | None = field(
        default=None,
        metadata={
            "help": "a fixed episode suite (shipped name, e.g. gauntlet, or a .json path) instead of "
            "--episodes/--domains/--seed's draws"
        },
    )
    out: str = field(
        default="runs/safety",
        metadata={"help": "output directory (finished configurations are kept in <out>/configs and reused by a rerun)"},
    )

    def __post_init__(self):
        check_bounds(self)  # every shield is one of SHIELD_MODES
        if self.suite is not None:
            load_suite(self.suite)
        check_sweep_names(self.perceptions, self.shields)
        for p in self.perceptions:
            resolve_perception(p)
        self.policy_map()

    def policy_map(self) -> dict[str, str | None]:
        """``{"*": policy, perception: own policy, ...}``; every own policy names one of
        ``perceptions``."""
        policies: dict[str, str | None] = {"*": self.policy}
        for name, path in parse_own_policies(self.own_policies):
            if name not in self.perceptions:
                raise ConfigError(
                    f"--own-policies names {name!r}, which is not among the perceptions ({', '.join(self.perceptions)})"
                )
            policies[name] = path
        return policies


def _previous_provenance(path: Path) -> dict | None:
    """The provenance (with its run's seconds) of the report a rerun over the same ``--out``
    replaces, if it has one."""
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    prov = old.get("provenance") if isinstance(old, dict) else None
    if not isinstance(prov, dict):
        return None
    return prov if "episodes_from" in prov else {**prov, "seconds": old.get("seconds")}


def benchmark_safety(config: SafetyConfig) -> dict:
    """Run :class:`SafetyConfig` and write safety.md/.json/.png; returns the report with the paths."""

    policies = config.policy_map()
    for pol in policies.values():
        resolve_policy(pol)
    resolve_domains(config.domains)
    suite = load_suite(config.suite) if config.suite else None
    previous = _previous_provenance(Path(config.out) / "safety.json")
    t0, tally = time.perf_counter(), {}
    report = safety_matrix(
        policies,
        config.perceptions,
        config.shields,
        config.episodes,
        config.domains,
        config.seed,
        config.execution,
        config.max_steps,
        config.sensors,
        suite=suite,
        resume_dir=Path(config.out) / "configs",
        progress=True,
        tally=tally,
    )
    report["seconds"] = time.perf_counter() - t0
    computed = tally["run"]  # a damaged stored file that was run again counts as run, not reused
    prov = {**run_record(), "results_version": RESULTS_VERSION}
    prov["configurations_run"], prov["configurations_reused"] = computed, tally["reused"]
    if computed == 0 and previous is not None:
        # Only re-tabulated: the episodes are the earlier run's, and its record says who ran them.
        prov["episodes_from"] = previous.get("episodes_from") or previous
    report["provenance"] = prov
    own = sorted(set(policies) - {"*"})
    report["protocol"] = f"b (own policies for {', '.join(own)})" if own else "a (one policy, perceptions swapped)"
    report["paths"] = write_report(report, config.out)
    return report
