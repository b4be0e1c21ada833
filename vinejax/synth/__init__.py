"""vinejax.synth."""
