"""Vision library of the virtual fashion show: pure computation, no web, no global state.

Where each step of the paper lives:
  section 2 (body, posture dictionary): body.py, skeleton.py, bvh.py, retarget.py, dictionary.py
  cameras and stage geometry: camera.py
  synthetic footage with ground truth: synth/
"""
