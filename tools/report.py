"""The report from every env's comparison (``RUNS/<env>/comparison.json``, written by
``tools/compare.py``) -> ``RUNS/report.md`` (or ``--out``), its figures in ``img/`` beside it, and
the page ``RUNS/report.html`` where the runs are there; trains nothing. The report itself is
:mod:`vmavc.lab.report`.
    python tools/report.py --runs runs
    python tools/report.py --runs docs/results --out docs/report.md   # the committed report (make report)
"""

from __future__ import annotations

from vmavc.cli import run_tool
from vmavc.lab.report import Config, main

__all__ = ["Config", "main"]

if __name__ == "__main__":
    run_tool(main, Config)
