"""The FastAPI calibration service (uploads, jobs, results, previews); not built yet."""
