"""The command-line programs (thin argparse wrappers over prox_drake), run as scripts from a
checkout (``python programs/fit.py``) or, installed, through the console scripts of pyproject.toml."""
