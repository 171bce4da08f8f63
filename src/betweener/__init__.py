"""Betweener: a neural motion rig after SKEL-Betweener (Agrawal et al. 2024)."""


__version__ = "0.1.0"
