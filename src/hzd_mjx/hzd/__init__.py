"""The HZD-inspired controller (paper Sections II-B and III): Bezier virtual constraints over a time
phase, leg symmetry, foot placement, torso and ankle regulation, PD tracking.

Pure JAX, one environment per call; nothing here imports MuJoCo or knows which backend runs it.
"""
