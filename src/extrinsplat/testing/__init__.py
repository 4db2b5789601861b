"""What tests and benchmarks are made of: the slow, obviously correct references of every fast
kernel (`naive`, like stumpy's tests/naive.py) and synthetic scenes with known truth (`synthetic`).

    from extrinsplat.testing import naive, synthetic
"""
