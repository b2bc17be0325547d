"""Train a PPO trigger shared by every loop of a network.

Settings come from flags or from a TOML file (``--settings FILE``, keys of
``agents.ppo.TrainSettings``: total_steps, reward, tx_cost, n_networks, seed, max_cycles,
checkpoint_every and a ``[ppo]`` table of hyper-parameters); flags given explicitly win.

Examples::

    python scripts/train.py --preset paper_network --reward team --steps 2000000 --out runs/team
    python scripts/train.py --settings my_run.toml --resume runs/team/checkpoint_1000000.zip
"""

from __future__ import annotations

import argparse
import sys
import time
import tomllib
from pathlib import Path

from agents.ppo import TrainSettings, train
from ebenv.config import load_toml, preset


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n", 1)[1],
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", default="paper_network", help="built-in network")
    g.add_argument("--config", type=Path, help="network configuration (TOML)")
    p.add_argument("--settings", type=Path, help="training settings (TOML)")
    p.add_argument("--reward", choices=["team", "individual"])
    p.add_argument("--tx-cost", type=float)
    p.add_argument("--steps", type=int, help="total agent-steps")
    p.add_argument("--networks", type=int, help="networks simulated in parallel")
    p.add_argument("--seed", type=int)
    p.add_argument("--max-cycles", type=int, help="training episode length")
    p.add_argument("--checkpoint-every", type=int, help="agent-steps between checkpoints")
    p.add_argument("--env", choices=["vec", "single"], default="vec")
    p.add_argument("--resume", type=Path, help="checkpoint to continue from")
    p.add_argument("--out", type=Path, default=Path("runs/ppo"), help="output folder")
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def settings_from(args: argparse.Namespace) -> TrainSettings:
    data: dict = {}
    if args.settings is not None:
        try:
            data = tomllib.loads(args.settings.read_text())
        except OSError as exc:
            raise ValueError(f"cannot read settings file {str(args.settings)!r}: {exc.strerror}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"settings file {str(args.settings)!r} is not valid TOML: {exc}") from None
    flags = {
        "reward": args.reward,
        "tx_cost": args.tx_cost,
        "total_steps": args.steps,
        "n_networks": args.networks,
        "seed": args.seed,
        "max_cycles": args.max_cycles,
        "checkpoint_every": args.checkpoint_every,
    }
    data |= {k: v for k, v in flags.items() if v is not None}
    return TrainSettings.from_mapping(data)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    try:
        config = load_toml(args.config) if args.config else preset(args.preset)
        s = settings_from(args)
        t0 = time.perf_counter()
        path = train(
            config,
            s.total_steps,
            reward=s.reward,
            seed=s.seed,
            out_dir=args.out,
            tx_cost=s.tx_cost,
            n_networks=s.n_networks,
            max_cycles=s.max_cycles,
            checkpoint_every=s.checkpoint_every,
            ppo=s.ppo,
            resume=args.resume,
            progress=not args.no_progress,
            env=args.env,
        )
    except ValueError as exc:
        print(f"train: error: {exc}", file=sys.stderr)
        return 2
    print(f"saved {path} after {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
