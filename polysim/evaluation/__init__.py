"""Judging results, not producing them: the 12 test solids, metrics against a truth, previews."""
