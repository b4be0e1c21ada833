"""Synthetic vine-tomato truss images with ground truth (tests, benchmarks, the README demo)."""

from vinejax.synth.dataset import write_dataset
from vinejax.synth.render import LIGHTS, PALETTES
from vinejax.synth.scene import SynthScene, generate_scene
from vinejax.synth.surfaces import BACKGROUNDS
from vinejax.synth.truss import SynthTruss, generate_belt, generate_truss, shift_truss

__all__ = ["SynthTruss", "SynthScene", "generate_truss", "generate_scene", "generate_belt", "shift_truss",
           "write_dataset", "BACKGROUNDS", "LIGHTS", "PALETTES"]
