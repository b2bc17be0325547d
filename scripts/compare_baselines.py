"""Compare every trigger on one network: baselines, analytic optima and learned PPO triggers.

Writes ``table.md``, ``results.csv``, ``results.json``, ``cost_vs_threshold.{png,svg}`` and,
with a learned model, ``learned_policy.{png,svg}`` into ``--out``; prints the table.

Examples::

    python scripts/compare_baselines.py --preset paper_network --model "PPO team=runs/team/model.zip"
    python scripts/compare_baselines.py --quick --out /tmp/compare
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agents.compare import Budget, compare, markdown_table, write_outputs
from ebenv.config import load_toml, preset


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n\n", 2)[2],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", default="paper_network")
    g.add_argument("--config", type=Path)
    p.add_argument("--model", action="append", default=[], metavar="NAME=PATH", help="a learned trigger (repeatable)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--networks", type=int, help="networks per evaluation")
    p.add_argument("--periods", type=int, help="periods per evaluation")
    p.add_argument("--quick", action="store_true", help="tiny budget (a smoke run)")
    p.add_argument("--out", type=Path, default=Path("results/compare"))
    args = p.parse_args(argv)
    try:
        from agents.ppo import load_trigger

        config = load_toml(args.config) if args.config else preset(args.preset)
        learned = {}
        for item in args.model:
            name, sep, path = item.partition("=")
            if not sep:
                name, path = Path(item).stem, item
            learned[name] = load_trigger(path, config)
        budget = Budget.quick() if args.quick else Budget()
        if args.networks or args.periods:
            from dataclasses import replace

            budget = replace(
                budget, n_networks=args.networks or budget.n_networks, n_periods=args.periods or budget.n_periods
            )
        comp = compare(config, learned, budget=budget, seed=args.seed, progress=sys.stderr.isatty())
        paths = write_outputs(comp, args.out)
    except ValueError as exc:
        print(f"compare: error: {exc}", file=sys.stderr)
        return 2
    print(markdown_table(comp))
    print(f"\nresults in {args.out}/: " + ", ".join(sorted(p.name for p in paths.values())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
