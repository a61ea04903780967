"""The paired comparison behind ``fss orderings``, on hand-made result cells."""

from __future__ import annotations

import pytest

from ncl.orderings import compare, orderings_markdown


def _cell(seeds):
    return {"miou": sum(seeds) / len(seeds), "per_seed_miou": seeds}


def test_compare_pairs_the_seeds():
    c = compare(_cell([90.0, 92.0, 91.0]), _cell([89.0, 92.5, 90.0]))
    assert c["diff"] == pytest.approx(0.5) and c["wins"] == 2 and c["seeds"] == 3 and c["held"]
    assert c["diff_std"] == pytest.approx(0.8660254, rel=1e-6)  # std of (1, -0.5, 1)


def test_compare_needs_the_same_seeds():
    with pytest.raises(ValueError, match="3 and 2 seeds"):
        compare(_cell([1.0, 2.0, 3.0]), _cell([1.0, 2.0]))


def test_markdown_says_how_firmly_a_claim_held():
    rows = [
        {
            "table": "main",
            "fusion": "CMX",
            "shots": 1,
            "claim": "NCL > BAM",
            **compare(_cell([2.0, 3.0]), _cell([1.0, 1.0])),
        },
        {
            "table": "main",
            "fusion": "CMX",
            "shots": 1,
            "claim": "BAM > CWT",
            **compare(_cell([2.0, 0.0]), _cell([1.0, 0.5])),
        },
        {
            "table": "main",
            "fusion": "CMX",
            "shots": 1,
            "claim": "CWT > PANet",
            **compare(_cell([0.0, 0.0]), _cell([1.0, 1.0])),
        },
    ]
    md = orderings_markdown(rows).splitlines()
    assert "| yes |" in md[2] and "2/2" in md[2]
    assert "on the mean only" in md[3] and "1/2" in md[3]
    assert "**no**" in md[4] and "0/2" in md[4]
