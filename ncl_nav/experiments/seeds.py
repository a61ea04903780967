"""``ncl-nav benchmark seeds``: the safety benchmark replicated over PPO training seeds.

One trained policy is one sample of a training recipe; a difference between two perceptions
that one seed shows and another does not is not a result. This runs every training seed's
policy through the *same* episodes (a suite such as the gauntlet, or drawn episodes), in both
protocols —

* **(a)** ``policies``: one policy per seed (trained with oracle masks), every perception
  swapped in under it;
* **(b)** ``own_policies``: ``PERCEPTION=PATH`` items, one per seed, each perception under the
  policies trained with it —

and reports one row per seed (labelled by the training seed in the policy file's config), then,
per perception × shield, the interquartile mean across seeds × strata (domains or tiers) with a
stratified-bootstrap 95 % interval (:func:`~ncl_nav.experiments.stats.seed_aggregate`), then the
paired tests (:func:`~ncl_nav.experiments.stats.paired_tests`) between the perceptions of each
seed and over all seeds' episodes pooled. Finished configurations are stored by
:func:`~ncl_nav.experiments.safety.safety_matrix` in ``<out>/configs`` (keyed by the policy
file's hash), so a rerun, or a run with one more seed, redoes nothing.

``seeds.json`` holds the rows (each seed's summary and per-stratum figures, without episodes),
the ``aggregates``, the ``paired`` tests, the ``goals`` and every row's ``episodes`` (keyed
``protocol/perception/shield/seed index``), from which ``--retabulate`` rebuilds the rest. It is
strict JSON (:func:`~ncl_nav.experiments.reports.strict_json`): a figure without a value (NaN:
no leg met in a stratum) is written as ``null``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from envs.config import ConfigError, check_bounds
from envs.sensor_presets import SENSOR_PRESETS
from ncl_nav import MAX_EPISODE_STEPS
from ncl_nav.experiments.execution import ExecutionConfig
from ncl_nav.experiments.gauntlet import load_suite
from ncl_nav.experiments.goals import goal_checks, goal_lines
from ncl_nav.experiments.provenance import run_record
from ncl_nav.experiments.stats import paired_tests, seed_aggregate, summarise
from ncl_nav.nav.perception import perception_help, resolve_perception
from ncl_nav.nav.shield import SHIELD_MODES
from ncl_nav.rl.policy import RANDOM, Policy, resolve_policy

#: The columns a goal check is reported by (one check per protocol × training seed × shield).
GOAL_GROUP = ("protocol", "seed", "shield")

#: Figures aggregated across seeds: (summary key, column label).
METRICS = (
    ("safe_success", "safe success %"),
    ("success", "success %"),
    ("collision", "collision %"),
    ("collisions_per_100m", "collisions / 100 m"),
    ("chair_leg_contacts_per_100_encounters", "chair-leg contacts / 100 encounters"),
    ("frozen", "frozen %"),
)
#: Decimals shown per figure: a rate per 100 m is around 1, so one decimal would hide seed differences.
DIGITS = {"collisions_per_100m": 2}


@dataclass(frozen=True, kw_only=True)
class SeedsConfig:
    """``ncl-nav benchmark seeds``: each training seed's policy on the same episodes → per-seed rows,
    IQM across seeds with stratified-bootstrap intervals."""

    policies: tuple[str, ...] = field(
        default=(), metadata={"help": "protocol a: one policy (file or run folder) per training seed, comma-separated"}
    )
    own_policies: tuple[str, ...] = field(
        default=(), metadata={"help": "protocol b: PERCEPTION=PATH,... with one item per perception and seed"}
    )
    perceptions: tuple[str, ...] = field(
        default=("ncl", "vision", "panet", "oracle"),
        metadata={"help": f"protocol a's perceptions; {perception_help()}"},
    )
    shields: tuple[str, ...] = field(
        default=("mask",),
        metadata={"choices": SHIELD_MODES, "help": f"shield modes, comma-separated: {', '.join(SHIELD_MODES)}"},
    )
    suite: str | None = field(default="gauntlet", metadata={"help": "episode suite (name or .json); none: drawn"})
    episodes: int = field(default=200, metadata={"min": 1, "help": "drawn episodes per configuration (no suite)"})
    domains: str = field(default="novel", metadata={"help": "domains of the drawn episodes (no suite)"})
    seed: int = field(default=0, metadata={"min": 0, "help": "first episode seed"})
    strata: str = field(default="domain", metadata={"choices": ("domain", "tier"), "help": "the bootstrap's strata"})
    execution: ExecutionConfig = field(
        default_factory=ExecutionConfig,
        metadata={"nested": {"help": {"workers": "configurations run at a time (local processes or Ray CPUs)"}}},
    )
    max_steps: int = field(default=MAX_EPISODE_STEPS, metadata={"min": 1, "help": "episode step limit"})
    sensors: str | None = field(
        default=None, metadata={"choices": tuple(SENSOR_PRESETS), "help": "sensor preset (default: the policy's)"}
    )
    out: str = field(default="runs/seeds", metadata={"help": "output directory (finished configurations kept)"})
    retabulate: bool = field(
        default=False,
        metadata={
            "help": "re-tabulate <out>/seeds.json from the episodes it stores (no episode runs, no policy is needed): "
            "the current statistics and labels, stratified by --strata, on an earlier run"
        },
    )

    def __post_init__(self):
        check_bounds(self)
        if self.retabulate:
            if not (Path(self.out) / "seeds.json").is_file():
                raise ConfigError(f"--retabulate: {Path(self.out) / 'seeds.json'} does not exist")
            if self.policies or self.own_policies:
                raise ConfigError(
                    "--retabulate runs nothing: it takes --out (and --strata), not --policies/--own-policies"
                )
            return
        from ncl_nav.experiments.safety import check_sweep_names

        check_sweep_names(self.perceptions, self.shields)
        if not self.policies and not self.own_policies:
            raise ConfigError("give --policies (protocol a), --own-policies (protocol b) or both")
        if self.suite is not None and self.suite != "none":
            load_suite(self.suite)
        if self.strata == "tier" and (self.suite is None or self.suite == "none"):
            raise ConfigError("strata = 'tier' needs a suite with tiers; drawn episodes have domains only")
        for p in self.perceptions:
            resolve_perception(p)
        self.own_map()

    def own_map(self) -> dict[str, list[str]]:
        """Protocol b's ``{perception: [policy per seed]}``."""
        from ncl_nav.experiments.safety import parse_own_policies

        own: dict[str, list[str]] = {}
        for name, path in parse_own_policies(self.own_policies):
            resolve_perception(name)
            own.setdefault(name, []).append(path)
        return own


def _strata(run: dict, by: str) -> dict:
    return run["by_tier"] if by == "tier" else run["by_domain"]


def _value(summary: dict, key: str) -> float:
    m = summary.get(key)
    return float("nan") if m is None or m["value"] is None else float(m["value"])


def training_seed(policy: str | Path | None) -> int | str:
    """The seed a policy was trained with (its file's training config), or ``random`` for the
    random adversary: what a row is labelled by, since the order the policies are given in says
    nothing about how they were trained."""
    return RANDOM if policy is not None and str(policy) == RANDOM else Policy(resolve_policy(policy)).config.seed


def _check_distinct(label: str, pols: list, ids: dict, seeds: dict) -> None:
    """The same policy file twice among one perception's seeds (``ids``: each policy's file hash)
    would count one sample twice, and two files of one training seed (``seeds``) would make two
    rows that cannot be told apart."""
    for i, pol in enumerate(pols):
        for earlier in pols[:i]:
            if ids[str(pol)] == ids[str(earlier)]:
                raise ConfigError(f"{label}: policy {pol!r} is the same file as {earlier!r}; give each seed once")
            if seeds[str(pol)] == seeds[str(earlier)]:
                raise ConfigError(
                    f"{label}: policies {earlier!r} and {pol!r} were both trained with seed {seeds[str(pol)]}; "
                    "give one policy per training seed"
                )


#: The protocol label of the tests between the two protocols (one perception, one training seed).
CROSS = "a vs b"


def _pair(a_rows: dict, b_rows: dict, protocol: str, shield: str, a: str, b: str) -> list[dict]:
    """The paired tests of two sides (``{training seed: row}`` each) on the seeds both have, seed by
    seed, then over those seeds' episodes pooled (where that is two or more)."""
    both = [k for k in a_rows if k in b_rows]

    def record(seed, ea: list, eb: list) -> dict:
        return {"protocol": protocol, "seed": seed, "shield": shield, "a": a, "b": b, **paired_tests(ea, eb)}

    tests = [record(a_rows[k]["seed"], a_rows[k]["episodes"], b_rows[k]["episodes"]) for k in both]
    if len(both) > 1:
        ea = [e for k in both for e in a_rows[k]["episodes"]]
        eb = [e for k in both for e in b_rows[k]["episodes"]]
        tests.append(record("all", ea, eb))
    return tests


def _paired(rows: list[dict]) -> list[dict]:
    """Paired tests between the perceptions of each protocol × shield, training seed by training
    seed, then over the episodes of the seeds both have, pooled (where that is two or more); then,
    for a perception in both protocols, protocol (a) against (b) the same way (protocol
    :data:`CROSS`).

    In protocol (a) the two sides of a test share one policy; in protocol (b) each side is its own
    perception's policy of that training seed, so the test compares policy + perception. The
    cross-protocol test compares the two policies of one perception and training seed: what
    training on the perception's own masks did for it."""
    tests = []
    groups = dict.fromkeys((r["protocol"], r["shield"]) for r in rows)

    def side(protocol: str, shield: str, perception: str) -> dict:
        return {
            str(r["seed"]): r
            for r in rows
            if (r["protocol"], r["shield"], r["perception"]) == (protocol, shield, perception)
        }

    for protocol, shield in groups:
        perceptions = list(
            dict.fromkeys(r["perception"] for r in rows if (r["protocol"], r["shield"]) == (protocol, shield))
        )
        for i, a in enumerate(perceptions):
            for b in perceptions[i + 1 :]:
                tests += _pair(side(protocol, shield, a), side(protocol, shield, b), protocol, shield, a, b)
    for shield in dict.fromkeys(r["shield"] for r in rows):
        for perception in dict.fromkeys(r["perception"] for r in rows if r["protocol"] == "b"):
            a, b = side("a", shield, perception), side("b", shield, perception)
            tests += _pair(a, b, CROSS, shield, f"{perception} (a)", f"{perception} (b)")
    return tests


def run_seeds(config: SeedsConfig) -> dict:
    """Run every seed's configurations, then aggregate; writes ``seeds.md`` and ``seeds.json``
    (with ``config.retabulate``: :func:`retabulate_seeds`)."""
    from ncl_nav.experiments.safety import policy_identity, safety_matrices

    if config.retabulate:
        return retabulate_seeds(config)
    suite = load_suite(config.suite) if config.suite not in (None, "none") else None
    for pol in (*config.policies, *(p for ps in config.own_map().values() for p in ps)):
        resolve_policy(pol)  # a missing policy fails before anything runs
    every = (*config.policies, *(p for ps in config.own_map().values() for p in ps))
    seeds = {str(p): training_seed(p) for p in every}
    ids = {str(p): policy_identity(p) for p in every}
    _check_distinct("--policies", list(config.policies), ids, seeds)
    for perception, pols in config.own_map().items():
        _check_distinct(f"--own-policies {perception}", pols, ids, seeds)
    common = dict(
        shields=config.shields,
        episodes=config.episodes,
        domains=config.domains,
        seed=config.seed,
        execution=config.execution,
        max_steps=config.max_steps,
        sensors=config.sensors,
        suite=suite,
        resume_dir=Path(config.out) / "configs",
        progress=True,
    )
    t0 = time.perf_counter()
    # Every seed's configurations in one sweep: (protocol, seed index, policy, spec) per matrix.
    specs = [("a", i, pol, ({"*": pol}, config.perceptions)) for i, pol in enumerate(config.policies)]
    for perception, pols in config.own_map().items():
        specs += [("b", i, pol, ({perception: pol}, (perception,))) for i, pol in enumerate(pols)]
    reports = safety_matrices([spec for *_, spec in specs], **common)
    rows = [
        {
            "protocol": protocol,
            "seed_index": i,
            "seed": seeds[str(pol)],
            "policy": str(pol),
            "policy_sha256": ids[str(pol)],
            **r,
        }
        for (protocol, i, pol, _), report in zip(specs, reports)
        for r in report["runs"]
    ]
    meta = {
        **_made_by("benchmark seeds"),
        "seconds": time.perf_counter() - t0,
        "suite": None if suite is None else {k: suite.get(k) for k in ("suite", "version", "command")},
    }
    return _write(_tabulate(rows, config.strata, meta), config.out)


def _made_by(fallback: str) -> dict:
    """The project's record of who made a result (command, commit, machine, date:
    :func:`~ncl_nav.experiments.provenance.run_record`), the command ``fallback`` when run from Python."""
    record = run_record()
    return {**record, "command": record["command"] or fallback}


def _tabulate(rows: list[dict], strata_by: str, meta: dict) -> dict:
    """The report of ``rows`` (one per protocol × perception × shield × seed, with its episodes):
    the across-seed aggregates and the paired tests."""
    aggregates = []
    groups = dict.fromkeys((r["protocol"], r["perception"], r["shield"]) for r in rows)
    for protocol, perception, shield in groups:
        same = [r for r in rows if (r["protocol"], r["perception"], r["shield"]) == (protocol, perception, shield)]
        strata = list(dict.fromkeys(name for r in same for name in _strata(r, strata_by)))
        figures = {}
        for key, _ in METRICS:
            matrix = [[_value(_strata(r, strata_by).get(s, {}), key) for s in strata] for r in same]
            figures[key] = seed_aggregate(matrix)
        aggregates.append(
            {"protocol": protocol, "perception": perception, "shield": shield, "strata": strata, **figures}
        )
    paired = _paired(rows)
    return {
        **meta,
        "strata_by": strata_by,
        "rows": [{k: v for k, v in r.items() if k != "episodes"} for r in rows],
        "aggregates": aggregates,
        "paired": paired,
        # The issue's goals are protocol (a)'s: in (b) the two sides are different policies.
        "goals": goal_checks([t for t in paired if t["protocol"] == "a"], GOAL_GROUP),
        "episodes": {_row_key(r): r["episodes"] for r in rows},
    }


def _row_key(r: dict) -> str:
    return f"{r['protocol']}/{r['perception']}/{r['shield']}/{r['seed_index']}"


def _write(report: dict, out: str | Path) -> dict:
    from ncl_nav.experiments.jsonfiles import strict_json

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "seeds.json").write_text(strict_json(report, indent=1) + "\n")
    (out / "seeds.md").write_text(seeds_markdown(report) + "\n")
    report["paths"] = {"markdown": str(out / "seeds.md"), "json": str(out / "seeds.json")}
    return report


def retabulate_seeds(config: SeedsConfig) -> dict:
    """``--retabulate``: rebuild ``<out>/seeds.json`` and ``seeds.md`` from the episodes the file
    stores, with the current figures, aggregates (stratified by ``config.strata``) and paired tests;
    nothing runs. The rows keep their training seeds (a row without one takes it from its policy
    file, which must then exist and, where the row records its hash, be the same file), and the
    report keeps the run that made the episodes as ``episodes_from``."""
    from ncl_nav.experiments.safety import add_strata, policy_identity

    path = Path(config.out) / "seeds.json"
    old = json.loads(path.read_text())
    rows = []
    for r in old["rows"]:
        key = _row_key(r)
        if key not in old.get("episodes", {}):
            raise ConfigError(f"{path}: row {key} has no stored episodes; it cannot be re-tabulated")
        row = {**r, "episodes": old["episodes"][key]}
        if "seed" not in row:
            try:
                found = policy_identity(row["policy"])
            except (FileNotFoundError, ConfigError):
                raise ConfigError(
                    f"{path}: row {key} records no training seed and its policy {row['policy']} cannot be read; "
                    "add its 'seed' to the row"
                ) from None
            if row.get("policy_sha256") not in (None, found):
                raise ConfigError(f"{path}: row {key}'s policy {row['policy']} is not the file that ran its episodes")
            row["seed"] = training_seed(row["policy"])
        row["summary"] = summarise(row["episodes"])
        add_strata(row)  # the per-domain and per-tier figures of the current code
        if config.strata == "tier" and "by_tier" not in row:
            raise ConfigError(
                f"--strata tier: row {key}'s episodes have no tiers (drawn episodes); use --strata domain"
            )
        rows.append(row)
    source = old.get("episodes_from") or {
        k: old.get(k) for k in ("command", "commit", "machine", "date", "seconds") if k in old
    }
    meta = {
        **_made_by("benchmark seeds --retabulate"),
        "seconds": 0.0,
        "suite": old.get("suite"),
        "episodes_from": source,
    }
    return _write(_tabulate(rows, config.strata, meta), config.out)


def _fmt(m: dict, digits: int = 1) -> str:
    undefined = m["iqm"] is None or m["iqm"] != m["iqm"]  # null once read back from seeds.json
    return "–" if undefined else f"{m['iqm']:.{digits}f} [{m['low']:.{digits}f}, {m['high']:.{digits}f}]"


def seeds_markdown(report: dict) -> str:
    """Per-seed rows (by training seed), then the across-seed IQM table, then the paired tests."""
    from ncl_nav.experiments.reports import paired_lines

    head = " | ".join(label for _, label in METRICS)
    made = [f"`{report.get('command')}`", f"commit `{report.get('commit')}`", report.get("machine"), report.get("date")]
    lines = [f"*{' · '.join(x for x in made if x)}*", ""]
    src = report.get("episodes_from")
    if src:
        lines[-1:] = [
            f"*Re-tabulated; the episodes are those of `{src.get('command')}` · commit `{src.get('commit')}` · "
            f"{src.get('date')}*",
            "",
        ]
    lines += [
        f"| protocol | perception | shield | seed | {head} |",
        "|---|---|---|---|" + "---|" * len(METRICS),
    ]
    for r in report["rows"]:
        s = r["summary"]
        cells = [f"{_value(s, k):.{DIGITS.get(k, 1)}f}" if _value(s, k) == _value(s, k) else "–" for k, _ in METRICS]
        lines.append(f"| {r['protocol']} | {r['perception']} | {r['shield']} | {r['seed']} | {' | '.join(cells)} |")
    lines += [
        "",
        f"**Across seeds**: interquartile mean over seeds × {report['strata_by']}s, 95 % stratified-bootstrap "
        "interval in brackets",
        "",
        f"| protocol | perception | shield | seeds | {head} |",
        "|---|---|---|---|" + "---|" * len(METRICS),
    ]
    for a in report["aggregates"]:
        cells = [_fmt(a[k], DIGITS.get(k, 1)) for k, _ in METRICS]
        seeds = a[METRICS[0][0]]["seeds"]
        lines.append(f"| {a['protocol']} | {a['perception']} | {a['shield']} | {seeds} | {' | '.join(cells)} |")
    if report.get("paired"):
        lines += ["", *paired_lines(report["paired"], ("protocol", "seed", "shield"))]
        lines += [
            "",
            "Seed *all*: the episodes of the seeds both sides have, pooled. An episode appears once per seed and "
            "the bootstrap resamples them as independent, so its interval is narrower than a seed-level one "
            "(the across-seed table above is that). In protocol b the two sides are different policies: the "
            "test compares policy + perception. Protocol *a vs b* pairs one perception's two policies of one "
            "training seed, protocol a's and protocol b's: what training with its own perception did.",
        ]
    if report.get("goals"):
        lines += ["", *goal_lines(report["goals"], GOAL_GROUP)]
        lines += [
            "",
            "Seed *all* is the answer across seeds: the episodes of every seed pooled, as in the paired tests "
            "above; each seed's rows show whether it holds seed by seed.",
        ]
    return "\n".join(lines)
