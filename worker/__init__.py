"""The RQ worker layer that runs ``soac.calibrate()``; not built yet."""
