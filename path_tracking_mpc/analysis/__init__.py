"""What a run's bag says: measurements and metrics read back from the MCAP (``from_bag``),
the analyze/compare reports (``report``), the figures (``plots``) and the paper's own
numbers and road (``paper``).
"""
