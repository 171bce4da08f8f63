"""Files: BVH, motion files (betweener.motion/1 JSON, NPZ) and atomic writes.

Reads and writes the formats of contracts.md on top of core/; a reader
refuses a bad file with one line naming what is wrong.
"""
