"""The FastAPI calibration service: drive-log uploads, jobs on an RQ queue, results, previews,
vehicles' accepted calibrations, webhooks and metrics (``service.app:create_app``)."""
