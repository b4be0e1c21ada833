"""vinejax.drivers."""
