"""Fit a whole PROX-layout dataset in parallel, resumably: local process pool or Ray cluster.

    python programs/fit_batch.py --dataset DIR --out OUT --mode prox --workers 2
    python programs/fit_batch.py --dataset PROX --out /shared/out --executor ray --address auto

See ``--help`` and docs/ray.md; the logic is in ``prox_drake.batch``.
"""

from __future__ import annotations

import sys

from prox_drake.batch.cli import main

if __name__ == "__main__":
    sys.exit(main())
