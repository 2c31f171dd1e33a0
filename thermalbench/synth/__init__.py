"""The synthetic rig: a procedural city, a drive through it, and the rig's sensors writing real recordings.

Use :func:`synthesize` (or ``thermalbench synth``); see docs/synthetic-data.md.
"""

from thermalbench.synth.config import SynthConfig
from thermalbench.synth.generate import SynthResult, synthesize

__all__ = ["SynthConfig", "SynthResult", "synthesize"]
