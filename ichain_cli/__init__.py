"""ichain: learn and control object interactions through other objects (Zhou, Burchfiel & Konidaris)."""

__version__ = "0.1.0"
