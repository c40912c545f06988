"""Experiments built on evaluation: `lcdp sweep` (sweep.py; grids in sweeps/), `lcdp quickstart`
(quickstart.py, a small sweep of its own) and `lcdp report` (report.py, success against context)."""
