"""Looking at results: the Meshcat review (live and static HTML), 2D overlays, decimation.

Modules: ``review`` (gathers a results folder: bodies, keypoints, camera, scene states; numpy),
``decimate`` (fixed vertex-clustering decimation reused across frames; numpy/scipy),
``overlay`` (2D drawings over the camera images; OpenCV), ``meshcat_view`` (the 3D view; the
only module here that imports pydrake, so importing this package does not load Drake),
``serve`` (the review page over HTTP: ``view.py``'s live view), ``browser`` (headless Chromium
screenshots), ``samples`` (stand-in results for tests and the size benchmark).
"""
