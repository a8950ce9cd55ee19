"""Synthetic drive logs of a procedural urban street, ray-cast with ground truth."""

from soac.synth.generator import SynthConfig, SynthLog, generate

__all__ = ["SynthConfig", "SynthLog", "generate"]
