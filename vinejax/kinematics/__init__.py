"""vinejax.kinematics."""
