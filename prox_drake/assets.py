"""Build the project's heavy cached assets once (``make setup`` runs ``python -m prox_drake.assets``).

Idempotent: an asset already in the cache is left alone.  Currently: the ANNY model npz
(about 30 s the first time).  Scene SDF grids are built per scene on first use.
"""

from __future__ import annotations

import sys

from prox_drake.body import anny


def main() -> int:
    path = anny.cache_path()
    if path.exists():
        print(f"ANNY assets: {path} (cached)")
    else:
        anny.build_cache(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
