"""One module per CLI command; each exposes a click command named ``command``."""

__all__: list[str] = []
