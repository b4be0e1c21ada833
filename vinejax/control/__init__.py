"""vinejax.control."""
