"""PSFA: personalized speech-driven 3D facial animation (style-content disentanglement).

The ML core. It imports nothing from ``service`` or ``worker``.
"""

__version__ = "0.1.0"
