"""Study of robots/panda.toml: both criteria (P1, P2) solved, compared, plotted and animated.

    python scripts/panda_line.py [--preset default] [--out results/panda] [--quiet] [--no-html] [--docs docs]

Solves ``robots/panda.toml`` minimising P1 = |tau_d|^2 and P2 = |tau|^2, saves
both results, prints one comparison table (with the gravity share of the
disturbance torque when gravity acts), and writes the figures (PNG) and an
offline HTML animation of both motions side by side into the output folder.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jdt_pin.study import study_main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(study_main(sys.argv[1:], ROOT / "robots" / "panda.toml"))
