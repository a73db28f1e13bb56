from handtrack.cli import main

main()
