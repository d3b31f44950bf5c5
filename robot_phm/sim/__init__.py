"""Simulation: synthetic measurement sets from a chosen truth, the hidden truth file, the PyBullet
UR3 cell the bridge runs, and a UR controller emulator (RTDE) on loopback."""
