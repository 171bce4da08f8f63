"""Evaluation: the metrics, the constraint protocols of contracts.md, Table 1 and 2, the
editing evaluation, the LAFAN1 benchmark and the figures.
"""
