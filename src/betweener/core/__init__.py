"""The core: rotations, kinematics, skeletons, contacts, and the exact post-pass.

Pure functions over any batch shape, in the conventions of rotations.py's
docstring (Y up, meters, quaternions (w, x, y, z)); nothing here knows about
files, networks or requests. Every other layer builds on it.
"""
