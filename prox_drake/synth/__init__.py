"""Synthetic benchmark with ground truth in the PROX layout (no pydrake here).

Modules: ``furniture`` (scan-like open-box furniture), ``scenes`` (procedural rooms),
``poses`` (ANNY interaction poses and gait), ``placement`` (exact contact / no-penetration
placement), ``sequences`` (walk, sit_down, stand_up at 30 fps), ``render`` (embree ray-cast
colour, mask and Kinect depth), ``keypoints`` (detector-like OpenPose noise model),
``generate`` (the PROX-layout writer; CLI: ``programs/make_synthetic.py``).
Frames: W world (metres, z-up, floor z = 0), C colour camera (OpenCV), D = IR camera.
"""

from prox_drake.synth.generate import SynthConfig, generate

__all__ = ["SynthConfig", "generate"]
