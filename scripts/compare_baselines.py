"""Compare every trigger on one network: baselines, analytic optima and learned PPO triggers.

The same as ``ebenv compare``: this script forwards its arguments to it, with the commands of
``agents.commands`` given explicitly (so it works where the entry points are not registered). Writes
``table.md``, ``results.csv``, ``results.json``, ``cost_vs_threshold.{png,svg}`` and, with a
learned model, ``learned_policy.{png,svg}`` into ``--out``, and prints the table.

Examples::

    python scripts/compare_baselines.py --preset paper_network --model "PPO team=runs/team/model.zip"
    python scripts/compare_baselines.py --quick --out /tmp/compare
"""

import sys

from agents.commands import register
from ebenv.cli import main

if __name__ == "__main__":
    sys.exit(main(["compare", *sys.argv[1:]], plugins=[register]))
