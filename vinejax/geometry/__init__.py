"""vinejax.geometry."""
