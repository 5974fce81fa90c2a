from skytrack.cli import main

main()
