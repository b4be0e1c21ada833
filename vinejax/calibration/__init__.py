"""vinejax.calibration."""
