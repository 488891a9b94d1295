"""``train-advisory stack``: the node stack from a YAML description."""

from __future__ import annotations

from train_advisory.app.supervisor import Stack, load_stack


def add_parser(sub) -> None:
    p = sub.add_parser("stack", help="start the node stack from a YAML description (restarts, signals)")
    p.add_argument("--config", required=True, help="stack YAML, e.g. config/stack/demo.yaml")
    p.set_defaults(func=run)


def run(args) -> int:
    return Stack(load_stack(args.config)).run()
