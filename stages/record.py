"""Campaign stage `cell`: a finished cell's record (its eval and train records, the viewpoint curves when the cell
runs them, the profile, the machine, the episode table) -> the campaign's `results` path, kept in git."""

import argparse
import sys
from pathlib import Path

from vggtdp.records import write_record


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--profile", required=True, help="the cell's params file")
    parser.add_argument("--eval", required=True, type=Path, help="the eval stage's record")
    parser.add_argument("--train", required=True, type=Path, help="the train stage's record")
    parser.add_argument("--viewpoint", type=Path, help="the viewpoint stage's record (a cell with `viewpoint: true`)")
    parser.add_argument("--out", required=True, type=Path)
    args = parser.parse_args()
    write_record(args.eval, args.train, args.profile, args.out, viewpoint=args.viewpoint)
    return 0


if __name__ == "__main__":
    sys.exit(main())
