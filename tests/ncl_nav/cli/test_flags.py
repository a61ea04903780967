"""The CLI is generated from the config dataclasses: every default lives once, and every
command is parse → config → one library call → print."""

from __future__ import annotations

import argparse
import dataclasses
import inspect

import pytest

from ncl_nav.cli import build_parser, dataset, fss, nav
from ncl_nav.cli.flags import add_flags, flag_defaults, from_args
from ncl_nav.nav.perception import PERCEPTIONS, perception_help
from ncl_nav.nav.shield import SHIELD_MODES


def _commands(parser: argparse.ArgumentParser, path=()):
    """(command path, its parser) of every leaf command."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
        return
    for name, p in subs[0].choices.items():
        yield from _commands(p, path + (name,))


def _field_default(cls, dest: str):
    """The dataclass default a flag's dest path leads to (``eval.adapt.lr`` → AdaptConfig().lr); a
    holding field's ``default_factory`` instance overrides the values it changes from the class's."""
    value, holder = None, None
    for part in dest.split("."):
        f = {f.name: f for f in dataclasses.fields(cls)}[part]
        value = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if holder is not None and getattr(holder, part) != getattr(type(holder)(), part):
            value = getattr(holder, part)
        holder = value if dataclasses.is_dataclass(value) else None
        cls = type(value) if holder is not None else None
    return value


def _required(cls) -> bool:
    return any(
        f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING for f in dataclasses.fields(cls)
    )


LEAVES = [(path, p) for path, p in _commands(build_parser())]


def test_every_command_with_options_is_generated_from_a_config_dataclass():
    generated = {path for path, p in LEAVES if p.get_default("config_class")}
    assert {
        ("dataset", "generate"),
        ("env", "render"),
        ("train",),
        ("evaluate",),
        ("demo",),
        ("benchmark", "safety"),
        ("fss", "pretrain"),
        ("fss", "eval"),
        ("fss", "tables"),
        ("fss", "figure"),
        ("fss", "orderings"),
    } <= generated


@pytest.mark.parametrize(
    "path, parser",
    [(p, q) for p, q in LEAVES if q.get_default("config_class")],
    ids=lambda x: " ".join(x) if isinstance(x, tuple) else "",
)
def test_flag_defaults_are_the_dataclass_defaults(path, parser):
    cls = parser.get_default("config_class")
    defaults = flag_defaults(parser)
    checked = 0
    for dest, default in defaults.items():
        if dest == "json":
            continue
        assert default == _field_default(cls, dest), f"{' '.join(path)}: --{dest} default {default!r}"
        checked += 1
    assert checked == len(defaults) - 1


def test_a_bare_command_builds_its_dataclass_default():
    parser = build_parser()
    args = parser.parse_args(["evaluate"])
    assert from_args(args.config_class, args) == args.config_class()
    args = parser.parse_args(["fss", "tables"])
    assert from_args(args.config_class, args) == args.config_class()


def test_a_field_without_a_flag_keeps_its_default_whatever_the_namespace_holds():
    # argparse puts the subcommand's name in args.command; TrainRun.command (no flag) is the
    # command line its provenance records and must not become "train".
    args = build_parser().parse_args(["train", "--out", "runs/x", "--seeds", "0"])
    assert args.command == "train" and from_args(args.config_class, args).command is None


def test_known_flag_spellings_and_defaults():
    """The shipped recipe and the flags the Makefile and docs use."""
    parser = build_parser()
    pre = parser.parse_args(["fss", "pretrain"])
    tables = parser.parse_args(["fss", "tables"])
    assert (
        from_args(pre.config_class, pre).pretrain.steps == from_args(tables.config_class, tables).pretrain.steps == 4000
    )  # `fss pretrain --method ncl` reproduces the shipped recipe
    ev = parser.parse_args(["fss", "eval", "--episodes", "3", "--yaw-offset", "5", "--epochs", "7", "--shots", "1,2"])
    run = from_args(ev.config_class, ev)
    assert (run.eval.episodes_per_domain, run.eval.yaw_offset_deg, run.eval.adapt.epochs, run.eval.shots) == (
        3,
        5.0,
        7,
        (1, 2),
    )
    tb = parser.parse_args(
        ["fss", "tables", "--steps", "1500", "--no-shipped", "--pretrain-lr", "1e-4", "--lr", "1e-5"]
    )
    run = from_args(tb.config_class, tb)
    assert (run.pretrain.steps, run.shipped, run.pretrain.lr, run.eval.adapt.lr) == (1500, False, 1e-4, 1e-5)
    gen = parser.parse_args(["dataset", "generate", "--out", "x", "--resolution", "48x36", "--lidar", "ust-10lx"])
    run = from_args(gen.config_class, gen)
    assert run.dataset.resolution == (48, 36) and run.dataset.lidar_config.rate_hz == 40.0
    tr = parser.parse_args(["train", "--out", "x", "--config", "default", "--no-progress"])
    run = from_args(tr.config_class, tr)
    assert run.train.env_config == "default" and run.progress is False


def test_choices_come_from_the_registries():
    parser = build_parser()
    helps = {a.dest: a for path, p in LEAVES if path == ("evaluate",) for a in p._actions}
    assert tuple(helps["shield"].choices) == SHIELD_MODES
    assert all(name in perception_help() for name in PERCEPTIONS)  # cwt and bam included
    assert "cwt" in perception_help() and "bam" in perception_help()
    with pytest.raises(SystemExit):
        parser.parse_args(["evaluate", "--shield", "bumper"])


def test_commands_are_thin():
    """No command function over 25 lines: the work is in ncl_nav.experiments."""
    for module in (dataset, nav, fss):
        for name, func in inspect.getmembers(module, inspect.isfunction):
            if name.startswith("cmd_"):
                lines = len(inspect.getsource(func).splitlines())
                assert lines <= 25, f"{module.__name__}.{name} is {lines} lines"


@dataclasses.dataclass(frozen=True)
class _Inner:
    rate: float = dataclasses.field(default=0.5, metadata={"min": 0.0, "max": 1.0})
    names: tuple[str, ...] = ("a", "b")


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Outer:
    paths: tuple[str, ...] = dataclasses.field(metadata={"positional": True, "nargs": "+"})
    inner: _Inner = dataclasses.field(default_factory=_Inner, metadata={"nested": {"prefix": "in-"}})
    size: tuple[int, int] = (160, 120)
    limit: int | None = None


def test_nested_and_positional_fields():
    p = argparse.ArgumentParser()
    add_flags(p, _Outer)
    got = from_args(_Outer, p.parse_args(["x", "y", "--in-rate", "0.25", "--in-names", "c", "--size", "8x6"]))
    assert got == _Outer(paths=("x", "y"), inner=_Inner(rate=0.25, names=("c",)), size=(8, 6), limit=None)
    assert from_args(_Outer, p.parse_args(["x", "--limit", "3"])).limit == 3
    with pytest.raises(SystemExit):  # argparse: exit 2 with the usage line
        p.parse_args(["x", "--size", "big"])


def test_learned_perceptions_are_the_shipped_weights():
    from ncl.weights import SHIPPED
    from ncl_nav.nav.perception import LEARNED

    assert sorted(LEARNED) == sorted(p.stem for p in SHIPPED.glob("*.safetensors"))


def test_method_help_lists_every_registered_method():
    from ncl.models import METHODS

    (pretrain,) = [q for path, q in LEAVES if path == ("fss", "pretrain")]
    (method,) = [a for a in pretrain._actions if a.dest == "pretrain.method"]
    assert all(m in method.help for m in METHODS)
