"""The RQ worker layer: a job id in, ``soac.calibrate()`` with progress and stop callbacks, the
result, previews and checkpoints out to storage (``worker.tasks``, ``worker.main``)."""
