"""Typed stub of the Rust extension module ``tactinsert._native``."""

__version__: str

def num_threads() -> int:
    """Number of threads the native code uses for batch work."""

def versions() -> list[tuple[str, str]]:
    """(crate, version) of the native module and its pure crates."""
