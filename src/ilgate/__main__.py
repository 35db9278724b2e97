from ilgate.cli import main

main()
