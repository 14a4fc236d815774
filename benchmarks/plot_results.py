"""Draw the benchmarks' figures from the markdown tables of benchmarks/RESULTS.md.

    python benchmarks/plot_results.py [--results benchmarks/RESULTS.md] [--out docs/figures]

Writes (PNG, 100 dpi):

* ``bench_sequence_scaling.png``: sequence fitting, scaling in T (``### Scaling in T — session N``
  tables of bench_sequence.py): seconds per output frame and peak resident memory (MB) against
  the number of frames T, one line per session.
* ``bench_priors_ablation.png``: the newest ``## bench_priors.py`` table: V2V and p.V2V (mm) of
  every configuration, rgb and prox defaults marked.

The tables are the record; the figures are redrawn from them (no benchmark is rerun).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DPI = 100


def sections(markdown: str) -> list[tuple[str, list[list[dict]]]]:
    """``[(heading, [table, ...])]`` in file order; a table is a list of rows ``{column: cell}``
    (cells stripped of ``**`` emphasis)."""
    out: list[tuple[str, list[list[dict]]]] = []
    heading, tables, block = "", [], []

    def flush_block():
        if len(block) >= 2:
            header = [c.strip() for c in block[0].strip().strip("|").split("|")]
            rows = []
            for line in block[2:]:
                cells = [c.strip().replace("**", "") for c in line.strip().strip("|").split("|")]
                rows.append(dict(zip(header, cells)))
            tables.append(rows)
        block.clear()

    for line in markdown.splitlines():
        if line.startswith("#"):
            flush_block()
            if heading or tables:
                out.append((heading, tables))
            heading, tables = line.lstrip("#").strip(), []
        elif line.startswith("|"):
            block.append(line)
        else:
            flush_block()
    flush_block()
    out.append((heading, tables))
    return out


def _number(cell: str) -> float | None:
    m = re.match(r"\s*([-+]?\d+(?:\.\d+)?)", cell or "")
    return float(m.group(1)) if m else None


def scaling_tables(secs) -> list[tuple[str, list[dict]]]:
    """``[(session label, rows)]`` of the "Scaling in T — session N" sections (first table each)."""
    out = []
    for heading, tables in secs:
        m = re.match(r"Scaling in T\s*[—-]+\s*(session \d+)", heading)
        if m and tables and "T" in tables[0][0]:
            out.append((m.group(1), tables[0]))
    return out


def plot_scaling(tables, path: Path) -> Path:
    """s/frame and peak RSS against T, one line per session (repeated T: the first row)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, (ax_t, ax_m) = plt.subplots(1, 2, figsize=(9, 3.4))
    for label, rows in tables:
        points: dict[float, tuple[float, float | None]] = {}
        for r in rows:
            T, spf = _number(r.get("T", "")), _number(r.get("s/frame", ""))
            if T is not None and spf is not None and T not in points:
                points[T] = (spf, _number(r.get("peak RSS MB", "")))
        Ts = sorted(points)
        ax_t.plot(Ts, [points[t][0] for t in Ts], marker="o", label=label)
        ax_m.plot(Ts, [points[t][1] for t in Ts], marker="o", label=label)
    for ax, ylabel in ((ax_t, "wall s per output frame"), (ax_m, "peak resident memory (MB)")):
        ax.set_xscale("log", base=2)
        ax.set_xticks([30, 60, 120, 240])
        ax.set_xticklabels(["30", "60", "120", "240"])
        ax.set_xlabel("frames T (windows of 30, overlap 10)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    ax_t.set_ylim(bottom=0)
    ax_t.legend(fontsize=7)
    fig.suptitle("bench_sequence.py: sequence fitting, scaling in T (loaded 2-core machine)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def priors_table(secs) -> tuple[str, list[dict]]:
    """The newest (first in the file) bench_priors.py section's table."""
    for heading, tables in secs:
        if heading.startswith("bench_priors.py") and tables and "configuration" in tables[0][0]:
            return heading, tables[0]
    raise ValueError("no bench_priors.py table in the results file")


def plot_priors(heading: str, rows: list[dict], path: Path) -> Path:
    """Horizontal bars of V2V and p.V2V (mm) per configuration (table order), defaults in bold."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    import numpy as np

    names = [f"{r['configuration']}" + ("" if r["configuration"].endswith(f"({r['mode']})") else f" [{r['mode']}]")
             for r in rows]
    v2v = np.array([_number(r["V2V"]) for r in rows])
    pv2v = np.array([_number(r["p.V2V"]) for r in rows])
    y = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(9, 0.28 * len(rows) + 1.2))
    ax.barh(y - 0.2, v2v, 0.4, label="V2V", zorder=2)
    ax.barh(y + 0.2, pv2v, 0.4, label="p.V2V (Procrustes)", zorder=2)
    for i, r in enumerate(rows):
        if r["configuration"].startswith("defaults"):
            ax.axhspan(i - 0.5, i + 0.5, color="gold", alpha=0.25, lw=0, zorder=0)
    ax.set_yticks(y)
    ax.set_yticklabels(names, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("mean vertex error (mm), 78 synthetic frames")
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    m = re.search(r"session \d+", heading)
    ax.set_title(f"bench_priors.py: one change against the defaults per row{f' ({m.group(0)})' if m else ''}",
                 fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=REPO / "benchmarks" / "RESULTS.md")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "figures")
    args = parser.parse_args(argv)
    try:
        secs = sections(args.results.read_text())
        scaling = scaling_tables(secs)
        if not scaling:
            raise ValueError("no 'Scaling in T — session N' table in the results file")
        written = [plot_scaling(scaling, args.out / "bench_sequence_scaling.png"),
                   plot_priors(*priors_table(secs), args.out / "bench_priors_ablation.png")]
    except (OSError, ValueError, KeyError) as exc:
        print(f"error: {args.results}: {exc}", file=sys.stderr)
        return 2
    for p in written:
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
