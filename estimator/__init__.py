"""Vision library of the virtual fashion show: pure computation, no web, no global state.

Where each step of the paper lives:
  section 2 (body, posture dictionary): body.py, skeleton.py, bvh.py, retarget.py, dictionary.py
  cameras and stage geometry: camera.py
  synthetic footage with ground truth: synth/
"""

import os as _os

# Numba's parallel loops run on OpenMP threads (the "omp" threading layer). By default
# libgomp keeps them spinning after each loop, which on a 2-core machine steals the CPU
# from the per-camera OpenCV threads that run between the posture searches (row d of
# `OMP_WAIT_POLICY=ACTIVE make bench` against `make bench`, docs/performance.md). Set before numba loads
# OpenMP; an explicit setting in the environment wins.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
