"""vinejax.vision."""
