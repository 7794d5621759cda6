"""Doppel: footage of people in, animatable 3D humans out."""

__version__ = "0.1.0"
