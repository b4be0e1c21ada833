"""Synthetic vine-tomato truss images with ground truth (tests, benchmarks, the README demo)."""

from vinejax.synth.truss import SynthTruss, generate_belt, generate_truss

__all__ = ["SynthTruss", "generate_truss", "generate_belt", "write_dataset"]


def __getattr__(name: str):
    if name == "write_dataset":  # imported lazily: it pulls in tqdm
        from vinejax.synth.dataset import write_dataset

        return write_dataset
    raise AttributeError(name)
