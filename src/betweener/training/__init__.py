"""Training: the run (config, schedule, resumable checkpoints, validation) and the editing
model's training pairs and losses.
"""
