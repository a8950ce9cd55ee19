"""Trust without ground truth: the assessment after a run (evidence, restarts, uncertainty) and
the verdict it leads to. The probes it renders live in :mod:`soac.calib.probes`, beside the
registration they measure; the drive's observability in :mod:`soac.log.observability`."""
