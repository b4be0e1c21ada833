"""Synthetic vine-tomato truss images with ground truth (tests, benchmarks, the README demo)."""

from vinejax.synth.dataset import write_dataset
from vinejax.synth.truss import SynthTruss, generate_belt, generate_truss

__all__ = ["SynthTruss", "generate_truss", "generate_belt", "write_dataset"]
