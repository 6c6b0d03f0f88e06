"""Train a named config with fields replaced: ``benches/train_variant.py rl_star OUT --seed 1
--set augment_symmetry=true --set network.critic_env=true``.

The experiments of docs/results.md that change one knob of a paper config (session 11's critic
one-hot, session 13's symmetry augmentation) are run with this; the run folder is that of
``tactinsert train`` (config.json records the change) and evaluates with ``tactinsert evaluate``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from typing import Any

from tactinsert.training import get_config, train


def replaced(obj: Any, dotted: str, value: Any) -> Any:
    """``obj`` (a dataclass) with the field at ``dotted`` (``a.b.c``) set to ``value``."""
    head, _, rest = dotted.partition(".")
    names = {f.name for f in dataclasses.fields(obj)}
    if head not in names:
        raise SystemExit(f"--set: {type(obj).__name__} has no field {head!r} (has {sorted(names)})")
    new = replaced(getattr(obj, head), rest, value) if rest else value
    return dataclasses.replace(obj, **{head: new})


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("config", help="a named config (tactinsert train --help lists them)")
    p.add_argument("out", help="run folder")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--name", default=None, help="the run's config name (default CONFIG_variant)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=JSON",
        help="a field of TrainConfig, dotted, and its value as JSON (repeatable)",
    )
    args = p.parse_args()
    cfg = get_config(args.config)
    for item in args.set:
        key, sep, text = item.partition("=")
        if not sep:
            raise SystemExit(f"--set: expected FIELD=JSON, got {item!r}")
        cfg = replaced(cfg, key, json.loads(text))
    cfg = dataclasses.replace(cfg, name=args.name or f"{args.config}_variant")
    train(cfg, args.out, seed=args.seed, progress=False)


if __name__ == "__main__":
    main()
