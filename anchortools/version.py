"""The toolkit's version (one definition; the package, saved files and the CLI read it here)."""

__version__ = "0.1.0"
