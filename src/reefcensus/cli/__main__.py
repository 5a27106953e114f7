from reefcensus.cli import main

main()
