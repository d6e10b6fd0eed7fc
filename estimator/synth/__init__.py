"""Synthetic multi-camera footage with ground truth: scenarios, choreography, stage, renderer."""
