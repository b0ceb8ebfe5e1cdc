"""pomp-jax: POMP (physics-constrainable motion generation through phase manifolds) in pure JAX.

The package's floors and rooms: docs/architecture.md (checked by tests/test_architecture.py).
"""

__version__ = "0.1.0"
