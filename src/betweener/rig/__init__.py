"""The rig: requests, the inbetweener that answers them (with long shots, foot locks and the
exact pass), the fast runtimes, and the editing sessions (shots, undo history, projects).
"""
