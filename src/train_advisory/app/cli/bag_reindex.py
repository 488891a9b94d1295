"""``train-advisory bag-reindex FOLDER``: make an unfinished recording readable again, like
``ros2 bag reindex``. The MCAP file of a recorder that was killed or lost its power has no summary
and no footer; its complete records are written again as a finished MCAP file and metadata.yaml
is rebuilt from what is there (:func:`train_advisory.io.bag.reindex`). A bag that is complete
already only gets its metadata.yaml rebuilt."""

from __future__ import annotations

import argparse

from train_advisory.io.bag import reindex


def add_parser(sub) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "bag-reindex", help="rebuild a rosbag2 folder's metadata.yaml (and an unfinished MCAP file's index)")
    p.add_argument("folder", nargs="+", metavar="FOLDER", help="rosbag2 folder(s) (metadata.yaml + one MCAP file)")
    p.set_defaults(func=run)


def run(args) -> int:
    for folder in args.folder:
        print(f"bag-reindex: {reindex(folder).describe()}")
    return 0
