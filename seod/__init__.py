"""seod — safety-aware energy optimization runtime (see SEO.md)."""

__version__ = "0.1.0"
