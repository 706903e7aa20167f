"""Reproduction of the thesis's case studies (chapters 3, 4 and 5).

``python -m tools.reproduce chapter3 chapter4 chapter5 [--quick] [--json PATH]
[--figures DIR]`` prints one table per case and writes machine-readable rows.
"""
