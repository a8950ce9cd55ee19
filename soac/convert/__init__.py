"""Converters from public datasets and recordings to drive logs of the spec.

Each converter writes the source's own calibration as both ``prior`` and ``ground_truth``
(with zero time offsets: the sources are synchronised), so that a converted log can be
perturbed (``soac perturb``) and calibrated, and the result checked against the source.
"""
