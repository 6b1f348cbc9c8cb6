"""Orchestration above the library packages: predict a new motion, evaluate and report, the demo, the benchmark.

Each module here strings stages together; none holds an algorithm of its own (those live in the stage
packages below), so changing how a stage works never means changing these files.
"""
