"""The simulated world: servo-chain emulator, emulated arm, simulated camera, scenes, faults, ``run_sim``."""
