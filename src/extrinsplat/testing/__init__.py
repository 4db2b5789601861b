"""What tests and benchmarks are made of: slow references and synthetic scenes.

The slow, obviously correct references of every fast kernel (`naive`, like stumpy's tests/naive.py)
and synthetic scenes with known truth (`synthetic`).

    from extrinsplat.testing import naive, synthetic
"""
