"""Reference implementations (anchors) of segway_ocp's NMPC OCP in other tools, for benchmarks/bench_nmpc.py.

Not part of the package: do-mpc and rockit-meco are benchmark-only tools (``pip install do-mpc rockit-meco``).
"""
