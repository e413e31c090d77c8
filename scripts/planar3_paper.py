"""The paper's study on its 3-link planar arm: both criteria, comparison, figures, animation.

    python scripts/planar3_paper.py [--preset default|paper] [--out results/planar3] [--quiet]

Solves ``robots/planar3.toml`` minimising P1 = |tau_d|^2 and P2 = |tau|^2,
prints one comparison table and whether the paper's claims hold on these
numbers, writes the figures (PNG) and an offline HTML animation of both
motions side by side into the output folder.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from jdt_pin.study import run_paper_study  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="default", help="grid preset: default or paper (Table 1)")
    parser.add_argument("--out", default="results/planar3", help="output folder")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--no-html", action="store_true", help="skip the HTML animation")
    parser.add_argument("--docs", default=None, metavar="DIR",
                        help="also copy the README's figures and table into DIR (e.g. docs)")
    args = parser.parse_args(argv)
    study = run_paper_study(args.preset, args.out, args.quiet, html=not args.no_html)
    if args.docs:
        docs = Path(args.docs)
        docs.mkdir(parents=True, exist_ok=True)
        for name in ("P1_overlay.png", "disturbance_motion.png", "torque_motion.png"):
            shutil.copyfile(Path(args.out) / name, docs / f"planar3_{name}")
        (docs / "planar3_table.md").write_text(study["table"] + "\n\n" + "\n".join(f"* {v}" for v in study["verdict"]) + "\n")
        print(f"copied the figures and the table into {docs}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
