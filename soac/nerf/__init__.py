"""Neural radiance fields for calibration: encodings, fields, sampling, rendering, losses.

Kept apart as in nerfstudio: field components (encodings), fields (MLPs over encodings),
model components (sampler, renderer, losses). Gradients flow from every rendered value back
to the ray origins and directions: coordinates are never detached, because the calibration
is learned through them.
"""
