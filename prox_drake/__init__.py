"""prox_drake: capture people inside scanned 3D scenes with Drake MathematicalPrograms.

Layers (see ARCHITECTURE.md): ``body`` (numpy body models with analytic Jacobians),
``scene`` (signed distance fields), ``camera``, ``io`` (PROX layout), ``synth``
(synthetic benchmark), ``eval`` (metrics).  Only the program/solve/viewer modules
import pydrake.
"""

__version__ = "0.1.0"
