"""Train a PPO trigger shared by every loop of a network.

The same as ``ebenv train``: this script forwards its arguments to it, with the commands of
``agents.commands`` given explicitly (so it works where the entry points are not registered).
Settings come from flags or from a TOML file (``--settings FILE`` with the keys of
``agents.ppo.TrainSettings``: total_steps, reward, tx_cost, n_networks, seed, max_cycles,
checkpoint_every and a ``[ppo]`` table of hyper-parameters); flags given explicitly win.

Examples::

    python scripts/train.py --preset paper_network --reward team --steps 10000000 --out runs/team
    python scripts/train.py --settings my_run.toml --resume runs/team/checkpoint_2000000.zip
"""

import sys

from agents.commands import register
from ebenv.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", *sys.argv[1:]], plugins=[register]))
