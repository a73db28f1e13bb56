__all__: list[str] = []

from handtrack.cli import main

main()
