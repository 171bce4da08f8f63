"""The networks: SKEL-Betweener, TwoStage, their inputs, masks, features and base motions,
and the registry that builds them and reads and writes their checkpoints.
"""
