"""Regenerate benchmarks/RESULTS.md (and results.json) on this machine.

Usage: .venv/bin/python benchmarks/run.py     (takes a few minutes)
"""

import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from cli.main import main  # noqa: E402

if __name__ == "__main__":
    here = os.path.join(ROOT, "benchmarks")
    sys.exit(main(["bench", "--json", os.path.join(here, "results.json"),
                   "--markdown", os.path.join(here, "RESULTS.md")]))
