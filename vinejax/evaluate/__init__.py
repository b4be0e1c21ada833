"""vinejax.evaluate."""
