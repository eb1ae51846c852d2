"""activetouch: learning active tactile perception through belief-space control (JAX)."""

__version__ = "0.1.0"
