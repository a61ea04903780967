"""``ncl-nav labels template|import`` and ``ncl-nav segment``: real robot data (see docs/real-data.md)."""

from __future__ import annotations

import argparse

from ncl_nav.cli.flags import from_args
from ncl_nav.cli.output import add_command, emit
from ncl_nav.experiments.real import (
    LabelsImportRun,
    LabelsSimulateRun,
    LabelsTemplateRun,
    SegmentRun,
    labels_import,
    labels_lines,
    labels_simulate,
    labels_template,
    segment_lines,
    segment_run,
)


def cmd_template(args: argparse.Namespace) -> None:
    r = labels_template(from_args(LabelsTemplateRun, args))
    emit(args, r, [f"wrote {len(r['files'])} frames to label in {r['out']} (open the folder in LabelMe)"])


def cmd_import(args: argparse.Namespace) -> None:
    r = labels_import(from_args(LabelsImportRun, args))
    emit(args, r, labels_lines(r))


def cmd_simulate(args: argparse.Namespace) -> None:
    r = labels_simulate(from_args(LabelsSimulateRun, args))
    emit(args, r, [f"wrote {len(r['frames'])} {r['model']} support masks to {r['out']}"])


def cmd_segment(args: argparse.Namespace) -> None:
    r = segment_run(from_args(SegmentRun, args))
    emit(args, r, segment_lines(r))


def add_parsers(sub) -> None:
    """``labels ...`` and ``segment`` on the top-level subparsers."""
    labels = sub.add_parser("labels", help="support masks for real data: write frames to label, import the labels")
    labels_sub = labels.add_subparsers(dest="action", required=True, metavar="ACTION")
    for name, cls, func, text in (
        ("template", LabelsTemplateRun, cmd_template, "write chosen frames as PNGs with empty LabelMe files"),
        ("import", LabelsImportRun, cmd_import, "read LabelMe / CVAT / PNG masks into the dataset's labels/"),
        ("simulate", LabelsSimulateRun, cmd_simulate, "the masks an annotator would draw for simulated frames (PNG)"),
    ):
        add_command(labels_sub, name, cls, func, text)
    add_command(
        sub,
        "segment",
        SegmentRun,
        cmd_segment,
        "masks for every frame with an adapted segmenter, overlay video, shield replay",
    )
