"""detect() on a held-out synthetic set (seeds 0–29; parameters were tuned on seeds >= 10000)."""

from __future__ import annotations

from vinejax.evaluate.metrics import summarize
from vinejax.synth import generate_truss
from vinejax.vision import detect

SEEDS = range(0, 30)


def test_held_out_synthetic_set():
    pairs = []
    for s in SEEDS:
        t = generate_truss(s)
        pairs.append((f"seed{s}", detect(t.image, t.px_per_mm), t.truth))
    summary = summarize(pairs)
    err = summary.errors()
    assert summary.tpr("tomatoes") >= 0.99
    assert summary.fdr("tomatoes") <= 0.01
    assert summary.tpr("junctions") >= 0.88
    assert summary.fdr("junctions") <= 0.15
    assert err["com"].mean() <= 3.0
    assert err["center"].mean() <= 2.5
    assert sum(e.status == "ok" for e in summary.images) >= 28
